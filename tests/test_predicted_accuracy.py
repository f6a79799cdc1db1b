"""Predicted accuracy (issue 27, item 9): the parameter covariance propagated to the pose agrees
with the held-out error of compensation over seeded machines, and the commands print and write it."""

import dataclasses

import numpy as np
import pytest
import yaml

from psu_opt.accuracy import PREDICTED_COLUMNS, predicted_accuracy, result_covariance
from psu_opt.cli import main
from psu_opt.config import load_config
from psu_opt.identification import identify
from psu_opt.identification.problem import identification_scales
from psu_opt.manipulator import ManipulatorModel, load_model
from psu_opt.measurement import simulate
from psu_opt.mechanisms import build_catalog, nominal_kinematics, sample_poses
from psu_opt.validation import held_out_errors, measured_errors
from tests.conftest import PAPER_CONFIG, ROOT

HEXAPOD = ROOT / "configs" / "hexapod.yaml"


def _setup(path, estimate):
    cfg = load_config(path)
    return dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, prior="none"),
                               tracker=dataclasses.replace(cfg.tracker, registration_estimate=estimate))


def _poses(cfg, n, rng):
    x = sample_poses(cfg, n, rng)
    return x[nominal_kinematics(cfg).reachable_poses(x)]


def _truth(cfg, rng):
    """A machine with tolerance-sized errors (uniform) of the config's set."""
    cat = build_catalog(cfg)
    names = [n for n in cat.subset(cfg.identification.parameters) if not n.startswith(("frame_", "reg_"))]
    s = identification_scales(cat, names) / cat.scales(names)
    return ManipulatorModel(cfg, tuple(zip(names, (s * rng.uniform(-1, 1, len(names))).tolist())))


def _machine(cfg, seed, n_fit=40, n_held=100):
    """A seeded machine (:func:`_truth`), its fit from ``n_fit`` noisy poses without a prior, and
    ``n_held`` held-out poses."""
    rng = np.random.default_rng(seed)
    truth = _truth(cfg, rng)
    meas = simulate(cfg, nominal_kinematics(cfg).inverse_poses(_poses(cfg, n_fit, rng)), truth.eps, rng,
                    noise_std_mm=0.015)
    return truth, identify(cfg, meas, "nonlinear"), _poses(cfg, n_held, rng)


def _rms(x):
    return float(np.sqrt(np.mean(np.square(np.concatenate(x)))))


@pytest.mark.parametrize("path, estimate, seeds", [(PAPER_CONFIG, "fixed", range(3)), (HEXAPOD, "fixed", range(3)),
                                                   (HEXAPOD, "translation", range(10, 12))],
                         ids=["psu_s", "hexapod", "hexapod-translation"])
def test_the_predicted_accuracy_matches_the_held_out_error_over_seeded_machines(path, estimate, seeds):
    cfg = _setup(path, estimate)
    pred_o, act_o, pred_p, act_p = [], [], [], []
    for seed in seeds:
        truth, fit, held = _machine(cfg, seed)
        names, C = result_covariance(fit)
        # The covariance in catalog units is the one whose diagonal the model file states.
        np.testing.assert_allclose(np.sqrt(np.diag(C)), [fit.std[n] for n in names], rtol=1e-9)
        acc = predicted_accuracy(fit, held)
        # With the registration fixed, the true base frame; else the model's own (its registration's).
        actual = (held_out_errors(truth, fit.model, held)[0] if estimate == "fixed"
                  else measured_errors(truth, fit.model, held))
        pred_o.append(acc.orientation_deg)
        act_o.append(actual.geodesic_deg)
        if acc.position_mm is not None:
            pred_p.append(acc.position_mm)
            act_p.append(actual.position_mm)
    ratio = _rms(act_o) / _rms(pred_o)
    print(f"{path.name} ({estimate}): held-out RMS / predicted RMS, orientation {ratio:.3f}", end="")
    assert 0.7 <= ratio <= 1.4
    assert (cfg.mechanism == "gough_stewart") == bool(pred_p)
    if pred_p:
        ratio_p = _rms(act_p) / _rms(pred_p)
        print(f", position {ratio_p:.3f}", end="")
        assert 0.7 <= ratio_p <= 1.4
    print()


def test_calibrate_compensate_and_validate_print_and_write_it(tmp_path, capsys):
    doc = yaml.safe_load(HEXAPOD.read_text())
    doc["identification"] = {**doc.get("identification", {}), "prior": "none"}
    config = tmp_path / "hexapod.yaml"
    config.write_text(yaml.safe_dump(doc))
    cfg = load_config(config)
    truth = _truth(cfg, np.random.default_rng(5))
    errors = tmp_path / "errors.yaml"
    errors.write_text(yaml.safe_dump({"errors": dict(truth.errors)}))
    rng = np.random.default_rng(6)
    header = ",".join(f"d{i}_mm" for i in range(1, 7))
    for name, n in (("poses.csv", 40), ("val_poses.csv", 30)):
        d = nominal_kinematics(cfg).inverse_poses(_poses(cfg, n, rng))
        (tmp_path / name).write_text(header + "\n" + "\n".join(",".join(f"{v:.9f}" for v in row) for row in d) + "\n")
    data, val, model, report = (tmp_path / f for f in ("data.csv", "val.csv", "model.yaml", "report"))
    assert main(["-q", "simulate", str(config), str(tmp_path / "poses.csv"), "--errors", str(errors), "--out", str(data)]) == 0
    assert main(["-q", "simulate", str(config), str(tmp_path / "val_poses.csv"), "--errors", str(errors), "--out",
                 str(val), "--seed", "1"]) == 0
    capsys.readouterr()
    assert main(["-q", "calibrate", str(config), str(data), "--out", str(model), "--report", str(report)]) == 0
    out = capsys.readouterr().out
    line = next(s for s in out.splitlines() if s.startswith("predicted accuracy over 200 workspace poses"))
    m = load_model(model)
    rec = m.record["predicted_accuracy"]
    assert f"orientation median {rec['orientation_deg']['median']:.3g} deg" in line
    assert f"95th percentile {rec['position_mm']['p95']:.3g} mm" in line
    assert rec["poses"] == 200 and len(rec["covariance"]) == len(rec["parameters"])
    import json
    results = json.loads((report / "results.json").read_text())
    assert results["predicted_accuracy"]["orientation_deg"] == pytest.approx(rec["orientation_deg"])
    assert (report / "predicted_accuracy.png").exists() and (report / "predicted_position_accuracy.png").exists()
    md = (report / "report.md").read_text()
    assert f"orientation median {rec['orientation_deg']['median']:.3g}°" in md

    targets = tmp_path / "targets.csv"
    targets.write_text("px_mm,py_mm,pz_mm,rx_deg,ry_deg,rz_deg\n0,0,480,1,-2,3\n10,-5,470,0,0,0\n")
    cmds = tmp_path / "cmds.csv"
    assert main(["-q", "compensate", str(model), str(targets), "--out", str(cmds), "--predicted-error"]) == 0
    rows = cmds.read_text().splitlines()
    assert rows[0].split(",")[-2:] == list(PREDICTED_COLUMNS)
    written = np.array([[float(v) for v in r.split(",")[-2:]] for r in rows[1:]])
    d = np.array([[float(v) for v in r.split(",")[6:12]] for r in rows[1:]])
    acc = predicted_accuracy(m, d_mm=d)
    np.testing.assert_allclose(written, np.stack([acc.orientation_deg, acc.position_mm], axis=1), atol=2e-9)
    # Without the flag the file is as before; a model without a covariance is refused in one line.
    assert main(["-q", "compensate", str(model), str(targets), "--out", str(tmp_path / "plain.csv")]) == 0
    assert (tmp_path / "plain.csv").read_text().splitlines()[0].endswith("d6_mm")
    capsys.readouterr()
    assert main(["-q", "compensate", str(config), str(targets), "--out", str(tmp_path / "x.csv"), "--predicted-error"]) == 2
    assert "no parameter covariance" in capsys.readouterr().err

    assert main(["-q", "validate", str(model), str(val)]) == 0
    out = capsys.readouterr().out
    assert "predicted accuracy against the measured error over these 30 poses" in out
    assert "  orientation: measured RMS" in out and "  position: measured RMS" in out
