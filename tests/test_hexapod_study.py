"""The hexapod's study (experiments/hexapod_study.yaml): its parts load, and a small version of it
runs through `psu-opt run` with position and orientation in its results and its headlines."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

from psu_opt.cli import main
from psu_opt.experiments.runner import load_experiment
from tests.conftest import ROOT

STUDY = ROOT / "experiments" / "hexapod_study.yaml"
CONFIG = ROOT / "configs" / "hexapod.yaml"


def parts() -> list[Path]:
    spec = yaml.safe_load(STUDY.read_text())
    return [STUDY.parent / p for p in spec["options"]["parts"]]


def small_part(path: Path, tmp_path: Path, **options) -> Path:
    """The part file ``path`` with ``options`` replaced, its config absolute, written into ``tmp_path``."""
    spec = yaml.safe_load(path.read_text())
    spec["config"] = str(CONFIG)
    spec["options"].update(options)
    out = tmp_path / path.name
    out.write_text(yaml.safe_dump(spec))
    return out


def test_the_study_and_its_parts_load_on_the_hexapod_config():
    resolved, config = load_experiment(STUDY)
    assert resolved["kind"] == "study" and config.mechanism == "gough_stewart"
    kinds = []
    for part in parts():
        r, c = load_experiment(part)
        assert c.mechanism == "gough_stewart" and Path(r["config"]) == CONFIG.resolve()
        kinds.append(r["kind"])
    assert kinds == ["simulate_calibration", "pose_planning", "linear_vs_nonlinear"]


def test_a_small_hexapod_study_reports_position_and_orientation_before_and_after(tmp_path, capsys):
    calibration = small_part(parts()[0], tmp_path, poses=30, repetitions=2, validation_poses=20)
    planning = small_part(next(p for p in parts() if "planning" in p.name), tmp_path, poses=[12], reference_poses=20,
                          candidates=100, criteria=["D"], random_designs=2, validation_poses=20)
    sweep = small_part(next(p for p in parts() if "linear_vs_nonlinear" in p.name), tmp_path, error_scale=[1.0],
                       home_offset_mm=[0.0], noise_mm=[0.015], poses=[30], repetitions=1, validation_poses=20,
                       headline_poses=30)
    study = tmp_path / "study.yaml"
    study.write_text(yaml.safe_dump({"kind": "study", "config": str(CONFIG), "seed": 0,
                                     "options": {"parts": [str(calibration), str(planning), str(sweep)]}}))
    out = tmp_path / "out"
    assert main(["run", str(study), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    res = json.loads((out / "results.json").read_text())
    assert list(res["parts"]) == ["1_simulate_calibration", "2_pose_planning", "3_linear_vs_nonlinear"]

    # The calibration: 45 of the 51 identifiable, every method after calibration below the nominal
    # model's held-out error, in position (mm) and orientation (deg), fitted frame and platform.
    (ts,) = res["parts"]["1_simulate_calibration"]["target_sets"]
    assert ts["identifiability"]["rank"] == 45
    for frame in ("fitted_frame", "platform_frame"):
        v = ts["validation"][frame]
        before = v["nominal model"]
        assert before["position_max_mm"] > 0.1 and before["geodesic_max_deg"] > 0.01
        assert set(v) == {"nominal model", "calibrated, linear", "calibrated, iterated", "calibrated, nonlinear"}
        for name, after in v.items():
            if name != "nominal model":
                assert after["position_max_mm"] < before["position_max_mm"] / 3
                assert after["geodesic_max_deg"] < before["geodesic_max_deg"] / 3
                assert set(after["max_abs_mm"]) == {"dpx", "dpy", "dpz"}
                assert set(after["max_abs_deg"]) == {"drx", "dry", "drz"}
    # The given errors are tolerance-sized: each within its tolerance.
    given = res["parts"]["1_simulate_calibration"]["given"]
    assert len(given) == 51 and all(abs(v) <= (0.5 if k.startswith("dl") else 0.1) for k, v in given.items()
                                    if not k.startswith("lc_"))

    # The planning: the D-optimal design and the random ones scored in position and orientation, the
    # planned poses in the hexapod's columns (mm, deg) and inside the workspace.
    plan = res["parts"]["2_pose_planning"]
    d, rand = plan["sweep"]["12"]["D"], plan["sweep"]["12"]["random"]
    assert d["position_max_mm"] > 0 and d["geodesic_max_deg"] > 0 and rand["position_max_mm"]["median"] > 0
    assert plan["reference"]["position_max_mm"]["median"] > 0
    poses = np.array(d["poses"])
    assert poses.shape == (12, 6) and np.all(np.abs(poses[:, :2]) <= 40.0) and np.all(np.abs(poses[:, 3:5]) <= 8.0)

    # The sweep: each method's held-out position and orientation, and a crossover for each.
    lvn = res["parts"]["3_linear_vs_nonlinear"]
    (trial,) = lvn["trials"]
    assert trial["status"] == "ok"
    for m in ("linear", "iterated", "nonlinear", "map"):
        assert trial["methods"][m]["held_out_max_mm"] > 0 and trial["methods"][m]["held_out_max_deg"] > 0
    assert set(lvn["crossover"]) == set(lvn["crossover_position"]) == {"0.015|0.0"}

    # The headlines are the computed numbers, position and orientation.
    v = ts["validation"]["fitted_frame"]
    line = next(ln for ln in printed.splitlines() if ln.startswith("part 1 (simulate_calibration)"))
    assert f"{v['nominal model']['position_max_mm']:.3g} mm, {v['nominal model']['geodesic_max_deg']:.3g} deg nominal" \
        in line
    after = v["calibrated, nonlinear"]
    assert f"nonlinear {after['position_max_mm']:.3g} mm, {after['geodesic_max_deg']:.3g} deg" in line
    for part in ("part 2 (pose_planning): median held-out max position error",
                 "part 2 (pose_planning): median held-out max orientation error",
                 "part 3 (linear_vs_nonlinear): at N = 30, linear identification costs more than 1.5x the best of the "
                 "other methods' (iterated, nonlinear, map) held-out max position error",
                 "held-out max orientation error: noise"):
        assert part in printed
    # The report draws the held-out errors (position and orientation panels) and the sweep's figures.
    text = (out / "report.md").read_text()
    for f in ("part1_held_out_targets_T1T2T3.png", "part2_planning_position.png", "part2_planning_poses.png",
              "part3_lvn_crossover_position.png", "part3_lvn_crossover.png"):
        assert (out / f).stat().st_size > 1000 and f"]({f})" in text
    assert "fitted frame position max (mm)" in text and "paper no noise" not in text


def test_tolerance_errors_are_seeded_and_tolerance_sized(tmp_path):
    from types import SimpleNamespace

    from psu_opt.experiments.calibration import given_errors
    from psu_opt.mechanisms import build_catalog
    _, config = load_experiment(parts()[0])
    cat = build_catalog(config)
    ctx = SimpleNamespace(seed=0, source=tmp_path / "x.yaml", path=lambda p: tmp_path / p)
    a = given_errors(ctx, cat, "tolerance", "standard")
    assert list(a) == cat.subset("standard")
    assert all(abs(v) <= cat.identification_scale(k) for k, v in a.items())
    assert a == given_errors(ctx, cat, "tolerance", "standard")
    assert a != given_errors(SimpleNamespace(**{**vars(ctx), "seed": 1}), cat, "tolerance", "standard")
    assert np.std(list(a.values())) > 0


def test_the_grid_is_refused_for_the_hexapod_in_one_line(tmp_path, capsys):
    spec = {"kind": "pose_planning", "config": str(CONFIG),
            "options": {"errors": "tolerance", "parameters": "standard", "grid": True}}
    exp = tmp_path / "plan.yaml"
    exp.write_text(yaml.safe_dump(spec))
    assert main(["run", str(exp), "--out", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "options.grid" in err[0] and "grid: false" in err[0]


def test_home_offsets_are_the_hexapods_leg_zeros():
    from psu_opt.experiments.linear_nonlinear import _truth, home_offset_names
    _, config = load_experiment(parts()[0])
    assert home_offset_names(config) == [f"dl{i}" for i in range(1, 7)]
    truth = _truth(config, ("dB1_x",), 1.0, 3.0, np.random.default_rng(0))
    assert set(truth) == {"dB1_x", *(f"dl{i}" for i in range(1, 7))}
    assert all(0 < abs(truth[f"dl{i}"]) <= 3.0 for i in range(1, 7))
