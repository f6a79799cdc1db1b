"""Issue 28, item 4: the set-up's limits honoured by every command, for both mechanisms.

- ``compensate`` refuses, by row, commands beyond ``limits.stroke_mm`` (and the joint limits) unless
  ``--allow-outside-limits``; the rows it names are checked against the written commands here, in
  plain NumPy from the config's numbers;
- ``predict`` gives notice of readings beyond them;
- ``plan`` prints a per-limit summary whose counts are POSES.json's, and a line of sight that no
  candidate pose meets is one line naming ``limits.line_of_sight``;
- ``simulate`` of a planned set writes exactly the targets the plan says are seen.
"""

from __future__ import annotations

import csv
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from threadpoolctl import threadpool_limits

from psu_opt.cli import main

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "psu_opt" / "data"
MECHANISMS = {
    "psu_s": (ROOT / "configs" / "paper_3psu_s.yaml", DATA / "targets_12.csv", ["psi_deg", "theta_deg", "phi_deg"],
              ["d1_mm", "d2_mm", "d3_mm"]),
    "gough_stewart": (ROOT / "configs" / "hexapod.yaml", DATA / "hexapod_targets_12.csv",
                      ["px_mm", "py_mm", "pz_mm", "rx_deg", "ry_deg", "rz_deg"], [f"d{i}_mm" for i in range(1, 7)]),
}
#: The hexapod's nests facing the tracker at the workspace's centre (tests/test_plan_hexapod.py): with an
#: acceptance of 8 deg each target is out of sight over about half the workspace.
HEXAPOD_NORMALS = {"T1": [-0.9508, 0.2905, -0.1075], "T2": [-0.9553, 0.2719, -0.1163],
                   "T3": [-0.9308, 0.3476, -0.1134]}


@pytest.fixture(autouse=True)
def one_thread():
    with threadpool_limits(limits=1):
        yield


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def columns(path, names):
    header, rows = read_csv(path)
    return np.array([[float(r[header.index(c)]) for c in names] for r in rows])


def write_config(tmp_path, mechanism, limits, name="limited.yaml"):
    raw = yaml.safe_load(MECHANISMS[mechanism][0].read_text())
    raw["limits"] = limits
    path = tmp_path / name
    path.write_text(yaml.safe_dump(raw))
    return path


def nominal_commands(tmp_path, mechanism):
    """The nominal commands of the packaged targets, from the config without limits."""
    config, targets, _, legs = MECHANISMS[mechanism]
    out = tmp_path / "free.csv"
    assert main(["compensate", str(config), str(targets), "--out", str(out)]) == 0
    return columns(out, legs)


def tight_stroke(d):
    """A stroke that every actuator's lowest command keeps and about a third of the rows' highest break."""
    return [float(d.min()) - 1.0, float(np.percentile(d.max(axis=1), 65))]


# ---- compensate ---------------------------------------------------------------------------------

@pytest.mark.parametrize("mechanism", sorted(MECHANISMS))
def test_compensate_refuses_by_row_the_commands_beyond_the_stroke(tmp_path, capsys, mechanism):
    _, targets, _, legs = MECHANISMS[mechanism]
    d_free = nominal_commands(tmp_path, mechanism)
    lo, hi = tight_stroke(d_free)
    cfg = write_config(tmp_path, mechanism, {"stroke_mm": [lo, hi]})
    out = tmp_path / "commands.csv"
    capsys.readouterr()
    assert main(["compensate", str(cfg), str(targets), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert not out.exists(), "a refusal writes nothing"
    assert err.count("\n") == 1 and "limits.stroke_mm" in err and "--allow-outside-limits" in err, err

    assert main(["compensate", str(cfg), str(targets), "--out", str(out), "--allow-outside-limits"]) == 0
    notice = capsys.readouterr().out
    d = columns(out, legs)
    np.testing.assert_allclose(d, d_free, atol=1e-9)  # the same commands, written as asked
    # Independently, from the written commands and the config's numbers: the rows beyond the stroke.
    outside = np.flatnonzero(np.any((d < lo) | (d > hi), axis=1))
    assert 0 < len(outside) < len(d), (len(outside), len(d))
    named = [int(m) - 2 for m in re.findall(rf"{re.escape(targets.name)}:(\d+)", err)]  # file line -> row
    assert named == list(outside[:3]), (named, outside)
    assert f"of {len(d)} targets" in err and f"at {len(outside)} (" in err
    assert f"the commands of {len(outside)} of {len(d)} targets are outside" in notice and "limits.stroke_mm" in notice
    header, rows = read_csv(out)
    assert header[-1] == "outside_limits" and header[:-1] == MECHANISMS[mechanism][2] + legs
    marked = [k for k, r in enumerate(rows) if r[-1]]
    assert marked == list(outside) and all(rows[k][-1] == "stroke_mm" for k in marked)


def test_compensate_names_the_joint_limit_a_row_breaks(tmp_path, capsys):
    """The 3-PSU&S's spherical joint cone is the platform's tilt theta: the rows refused are those
    whose theta exceeds it, read from the targets file."""
    _, targets, poses, legs = MECHANISMS["psu_s"]
    theta = columns(targets, ["theta_deg"])[:, 0]
    cone = float(np.percentile(theta, 60))
    cfg = write_config(tmp_path, "psu_s", {"spherical_cone_deg": cone})
    out = tmp_path / "commands.csv"
    assert main(["compensate", str(cfg), str(targets), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert not out.exists() and "limits.spherical_cone_deg" in err and "stroke" not in err, err
    outside = np.flatnonzero(theta > cone)
    assert f"at {len(outside)} (" in err
    assert main(["compensate", str(cfg), str(targets), "--out", str(out), "--allow-outside-limits"]) == 0
    _, rows = read_csv(out)
    assert [k for k, r in enumerate(rows) if r[-1]] == list(outside)
    assert {r[-1] for r in rows if r[-1]} == {"spherical_cone_deg"}


def test_within_the_limits_compensate_writes_its_columns_as_before(tmp_path, capsys):
    _, targets, poses, legs = MECHANISMS["psu_s"]
    d_free = nominal_commands(tmp_path, "psu_s")
    cfg = write_config(tmp_path, "psu_s", {"stroke_mm": [float(d_free.min()) - 1, float(d_free.max()) + 1]})
    out = tmp_path / "commands.csv"
    capsys.readouterr()
    assert main(["compensate", str(cfg), str(targets), "--out", str(out)]) == 0
    assert "NOTICE" not in capsys.readouterr().out
    assert read_csv(out)[0] == poses + legs


# ---- predict ------------------------------------------------------------------------------------

@pytest.mark.parametrize("mechanism", sorted(MECHANISMS))
def test_predict_gives_notice_of_readings_beyond_the_stroke(tmp_path, capsys, mechanism):
    _, targets, _, legs = MECHANISMS[mechanism]
    d = nominal_commands(tmp_path, mechanism)
    lo, hi = tight_stroke(d)
    readings = tmp_path / "readings.csv"
    readings.write_text(",".join(legs) + "\n" + "".join(",".join(f"{x:.9f}" for x in row) + "\n" for row in d))
    cfg = write_config(tmp_path, mechanism, {"stroke_mm": [lo, hi]})
    capsys.readouterr()
    assert main(["predict", str(cfg), str(readings), "--out", str(tmp_path / "poses.csv")]) == 0
    out = capsys.readouterr().out
    outside = np.flatnonzero(np.any((d < lo) | (d > hi), axis=1))
    line = next(x for x in out.splitlines() if "outside the configured limits" in x)
    assert line.startswith(f"NOTICE: {len(outside)} of {len(d)} actuator readings") and "limits.stroke_mm" in line
    named = [int(m) - 2 for m in re.findall(r"readings\.csv:(\d+)", line)]
    assert named == list(outside[:3])
    assert (tmp_path / "poses.csv").exists()


# ---- plan and simulate --------------------------------------------------------------------------

def psu_s_sight_limits():
    """Limits for the 3-PSU&S that each cut in: nests facing the tracker at the workspace's centre
    pose (20 deg acceptance), a stroke, the cone and a spacing."""
    from psu_opt.config import load_config
    from psu_opt.mechanisms.psu_s.kinematics import kinematics_for

    c = load_config(MECHANISMS["psu_s"][0])
    kin = kinematics_for(c.geometry, c.workspace)
    R0 = kin.rotations(np.radians([[np.mean(r) for r in (c.workspace.psi_deg, c.workspace.theta_deg,
                                                         c.workspace.phi_deg)]]))[0]
    tracker = np.array(c.tracker.registration_translation_mm)
    normals = {}
    for name, lt in zip(c.tracker.target_names, c.tracker.targets_mm):
        p = np.array([0, 0, c.geometry.h_mm]) + c.geometry.h0_mm * R0[:, 2] + R0 @ np.array(lt)
        normals[name] = [float(x) for x in R0.T @ (tracker - p) / np.linalg.norm(tracker - p)]
    return {"stroke_mm": [250.0, 470.0], "spherical_cone_deg": 27.0,
            "line_of_sight": {"acceptance_deg": 20.0, "normals": normals}, "min_spacing_deg": 2.0}


PLAN_LIMITS = {
    "psu_s": (psu_s_sight_limits, 20, 60, ["--errors", str(DATA / "table5_errors.yaml")]),
    "gough_stewart": (lambda: {"stroke_mm": [490.0, 590.0], "joint_cone_deg": {"base": 27.0, "platform": 33.0},
                               "line_of_sight": {"acceptance_deg": 8.0, "normals": HEXAPOD_NORMALS},
                               "min_spacing_deg": 3.0},
                      20, 60, ["--errors", str(DATA / "hexapod_errors.yaml")]),
}


@pytest.fixture(scope="module", params=sorted(PLAN_LIMITS))
def planned(request, tmp_path_factory):
    """(mechanism, config, poses file, console lines, the sidecar) of a plan under binding limits."""
    mechanism = request.param
    limits, n, candidates, _ = PLAN_LIMITS[mechanism]
    tmp = tmp_path_factory.mktemp(mechanism)
    cfg = write_config(tmp, mechanism, limits())
    out = tmp / "plan.csv"
    import contextlib
    import io

    buf = io.StringIO()
    with threadpool_limits(limits=1), contextlib.redirect_stdout(buf):
        assert main(["plan", str(cfg), "--poses", str(n), "--candidates", str(candidates), "--out", str(out),
                     "-q"]) == 0
    return mechanism, cfg, out, buf.getvalue().splitlines(), json.loads(Path(f"{out}.json").read_text())


def test_plan_prints_a_per_limit_summary_equal_to_the_sidecar(planned):
    mechanism, cfg, out, lines, side = planned
    s = side["limits_summary"]
    names = yaml.safe_load(cfg.read_text())["limits"]
    first = next(x for x in lines if x.startswith("limits: "))
    assert f"of {s['drawn']} random workspace poses, {s['unreachable']} unreachable and {s['near_singular']} " \
           "near-singular" in first
    keys = set(s["dropped_by_limit"])
    assert "stroke_mm" in keys and len(keys) >= 2
    for key, count in s["dropped_by_limit"].items():
        assert re.search(rf"limits\.{re.escape(key)} (\[[\d., -]+\]|[\d.]+) (mm|deg) dropped {count}\b", first), (key, first)
        assert key.split(".")[0] in names
    assert sum(s["dropped_by_limit"].values()) > 0, "the limits were meant to bind"
    assert f"{s['within_limits']} within them all, {s['candidates']} taken as candidates" in first
    assert s["candidates"] == side["candidates"] and s["within_limits"] <= s["drawn"] - s["unreachable"] - s["near_singular"]
    los = s["line_of_sight"]
    sight = next(x for x in lines if x.startswith("line of sight"))
    assert (f"{los['hidden_candidate_readings']} of {los['candidate_readings']} candidate target readings hidden, "
            f"{los['candidates_without_sight']} candidates saw no target and were left out") in sight
    # A pose that sees no target is never planned (it would be measured for nothing).
    assert all(side['targets_seen']), "a planned pose sees no target"
    assert (f"at the planned poses {los['hidden_planned_readings']} of {los['planned_readings']} target readings "
            f"hidden, at {los['planned_poses_with_hidden']} poses") in sight
    # The planned poses' hidden readings are those the sidecar's targets_seen leaves out.
    T = 3  # both configs have targets T1, T2, T3
    assert los["planned_readings"] == T * side["poses"]
    assert los["hidden_planned_readings"] == T * side["poses"] - sum(len(t) for t in side["targets_seen"])
    assert los["planned_poses_with_hidden"] == sum(len(t) < T for t in side["targets_seen"])
    assert los["hidden_planned_readings"] > 0, "the test needs a plan with hidden targets"
    spacing = next(x for x in lines if x.startswith("spacing"))
    assert f"{s['min_spacing']['candidates_too_close']} candidates lie closer" in spacing


def read_measurements(path):
    header, rows = read_csv(path)
    return [(r[header.index("pose")], r[header.index("target")]) for r in rows]


def test_simulate_of_a_planned_set_writes_exactly_the_seen_readings(planned, tmp_path, capsys):
    mechanism, cfg, poses, _, side = planned
    errors = PLAN_LIMITS[mechanism][3]
    data = tmp_path / "data.csv"
    capsys.readouterr()
    assert main(["simulate", str(cfg), str(poses), *errors, "--out", str(data)]) == 0
    out = capsys.readouterr().out
    expected = [(str(k), t) for k, seen in enumerate(side["targets_seen"]) for t in ("T1", "T2", "T3")
                if t in seen]
    got = read_measurements(data)
    assert sorted(got) == sorted(expected)
    hidden = 3 * side["poses"] - len(expected)
    assert f"left out {hidden} target readings" in out
    # The same poses without the sidecar: every target at every pose, as before.
    bare = tmp_path / "bare.csv"
    shutil.copy(poses, bare)
    assert main(["simulate", str(cfg), str(bare), *errors, "--out", str(tmp_path / "all.csv")]) == 0
    assert len(read_measurements(tmp_path / "all.csv")) == 3 * side["poses"]
    assert "left out" not in capsys.readouterr().out


def test_simulate_refuses_a_sidecar_that_does_not_match_the_poses(planned, tmp_path, capsys):
    mechanism, cfg, poses, _, side = planned
    short = tmp_path / "short.csv"
    lines = poses.read_text().splitlines()
    short.write_text("\n".join(lines[:-1]) + "\n")
    Path(f"{short}.json").write_text(json.dumps(side))
    out = tmp_path / "data.csv"
    assert main(["simulate", str(cfg), str(short), *PLAN_LIMITS[mechanism][3], "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "short.csv.json" in err and not out.exists(), err


def test_simulate_of_a_plan_with_kept_poses_reads_their_sight_too(planned, tmp_path, capsys):
    """``plan --fixed``: the kept poses come first in the file, their targets seen in the sidecar's
    kept_targets_seen, and simulate leaves out what either hides."""
    mechanism, cfg, poses, _, _ = planned
    out = tmp_path / "more.csv"
    assert main(["plan", str(cfg), "--fixed", str(poses), "--poses", "4", "--candidates", "60", "--seed", "3",
                 "--out", str(out), "-q"]) == 0
    side = json.loads(Path(f"{out}.json").read_text())
    seen = side["kept_targets_seen"] + side["targets_seen"]
    assert side["kept_poses"] == len(side["kept_targets_seen"]) > 0 and len(seen) == len(read_csv(out)[1])
    data = tmp_path / "data.csv"
    assert main(["simulate", str(cfg), str(out), *PLAN_LIMITS[mechanism][3], "--out", str(data)]) == 0
    expected = [(str(k), t) for k, s in enumerate(seen) for t in ("T1", "T2", "T3") if t in s]
    assert sorted(read_measurements(data)) == sorted(expected) and len(expected) < 3 * len(seen)


def _one_line_error(capsys, argv, *match):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(m in err[0] for m in match), err


@pytest.mark.parametrize("config, normals", [
    ("hexapod.yaml", {"T1": [0, 0, 1], "T2": [0, 0, 1], "T3": [0, 0, 1]}),
    ("paper_3psu_s.yaml", {"T1": [0, 0, -1], "T2": [0, 0, -1], "T3": [0, 0, -1]}),
])
def test_plan_with_no_target_in_sight_is_one_line_naming_the_line_of_sight(tmp_path, capsys, config, normals):
    # Nests facing away from the tracker (a normal's sign flipped): no candidate pose sees a target.
    # This was a traceback (NaN in the fast D path) for both mechanisms.
    raw = yaml.safe_load((ROOT / "configs" / config).read_text())
    raw["limits"] = {"line_of_sight": {"acceptance_deg": 5.0, "normals": normals}}
    cfg = tmp_path / "los.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    out = tmp_path / "plan.csv"
    _one_line_error(capsys, ["-q", "plan", str(cfg), "--poses", "20", "--out", str(out)],
                    str(cfg), "limits.line_of_sight", "no target is in sight")
    assert not out.exists() and not Path(f"{out}.json").exists()
