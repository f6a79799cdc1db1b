"""Planning for a real set-up: limits honoured, unseen targets left out, and a second round that
keeps the measured poses and helps where they are weak."""

import dataclasses

import numpy as np
import pytest

from psu_opt.cli import main
from psu_opt.compensation import commands
from psu_opt.mechanisms.psu_s.setup import SetupLimits
from psu_opt.config import config_from_dict, config_to_dict, load_config
from psu_opt.design import information, plan_poses
from psu_opt.mechanisms.psu_s.limits import joint_angles_deg, visible_targets
from psu_opt.design.planner import candidate_rows
from psu_opt.io import read_table
from psu_opt.mechanisms.psu_s.kinematics import kinematics_for
from psu_opt.manipulator import ManipulatorModel
from tests.conftest import PAPER_CONFIG, TABLE5_GIVEN, random_angles, with_identification


def _geodesic_deg(Ra, Rb):
    return np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)))


@pytest.fixture(scope="module")
def paper26():
    return with_identification(load_config(PAPER_CONFIG), parameters="paper-26")


def test_no_planned_pose_breaks_a_stroke_joint_or_spacing_limit(paper26):
    kin = kinematics_for(paper26.geometry, paper26.workspace)
    # Limits that cut into the workspace: each removes part of the random candidates.
    d_all = kin.inverse_poses(random_angles(paper26, 400, np.random.default_rng(0)))
    lo, hi = np.percentile(d_all, 10), np.percentile(d_all, 90)
    lim = SetupLimits(stroke_mm=((lo, hi),) * 3, spherical_cone_deg=25.0, u_radial_deg=(-25.0, 25.0),
                      u_tangential_deg=(-45.0, 10.0), min_spacing_deg=8.0)
    c = dataclasses.replace(paper26, limits=lim)
    plan = plan_poses(c, 20, "D", np.random.default_rng(1), candidates=150)
    R = kin.rotations(plan.poses)
    assert np.all((plan.d_mm >= lo) & (plan.d_mm <= hi))
    ang = joint_angles_deg(c, R, plan.d_mm)
    assert np.all(ang["cone"] <= 25.0) and np.all(np.abs(ang["u_radial"]) <= 25.0)
    assert np.all((ang["u_tangential"] >= -45.0) & (ang["u_tangential"] <= 10.0))
    gaps = [_geodesic_deg(R[i], R[j]) for i in range(len(R)) for j in range(i)]
    print(f"stroke [{lo:.1f}, {hi:.1f}] mm; closest planned pair {min(gaps):.2f} deg (limit 8)")
    assert min(gaps) >= 8.0
    # The cone is the platform tilt, computed independently: the angle of w from the base z axis.
    assert np.allclose(ang["cone"], np.degrees(np.arccos(R[:, 2, 2])))
    # Without the limits the same plan breaks them: they were binding.
    free = plan_poses(paper26, 20, "D", np.random.default_rng(1), candidates=150)
    assert not np.all((free.d_mm >= lo) & (free.d_mm <= hi)) or np.any(np.degrees(free.poses[:, 1]) > 25)


def _line_of_sight_config(cfg, acceptance_deg=20.0):
    """Nests that face the tracker at the workspace's centre pose: tilting and turning the platform
    takes each one out of sight over part of the workspace."""
    kin = kinematics_for(cfg.geometry, cfg.workspace)
    R0 = kin.rotations(np.radians([[np.mean(r) for r in (cfg.workspace.psi_deg, cfg.workspace.theta_deg,
                                                          cfg.workspace.phi_deg)]]))[0]
    tracker = np.array(cfg.tracker.registration_translation_mm)
    data = config_to_dict(cfg)
    normals = {}
    for name, lt in zip(cfg.tracker.target_names, cfg.tracker.targets_mm):
        p = np.array([0, 0, cfg.geometry.h_mm]) + cfg.geometry.h0_mm * R0[:, 2] + R0 @ np.array(lt)
        normals[name] = [float(x) for x in R0.T @ (tracker - p) / np.linalg.norm(tracker - p)]
    data["limits"] = {"line_of_sight": {"acceptance_deg": acceptance_deg, "normals": normals}}
    return config_from_dict(data, source="<los>")


def test_with_line_of_sight_every_planned_target_is_seen_and_unseen_ones_give_nothing(paper26):
    c = dataclasses.replace(_line_of_sight_config(paper26), identification=paper26.identification)
    kin = kinematics_for(c.geometry, c.workspace)
    ang = random_angles(c, 200, np.random.default_rng(3))
    R = kin.rotations(ang)
    seen = visible_targets(c, R)
    # Independently: the beam from each target to the tracker against the turned nest normal.
    tracker = np.array(c.tracker.registration_translation_mm)
    for k in range(0, 200, 17):
        for t, (lt, nt) in enumerate(zip(c.tracker.targets_mm, c.limits.target_normals)):
            p = np.array([0, 0, c.geometry.h_mm]) + c.geometry.h0_mm * R[k][:, 2] + R[k] @ np.array(lt)
            beam = tracker - p
            cos = (R[k] @ np.array(nt)) @ beam / np.linalg.norm(beam)
            assert seen[k, t] == (cos >= np.cos(np.radians(20.0)))
    assert 0.1 < seen.mean() < 0.9, seen.mean()
    rows = candidate_rows(c, ang, visible=seen)[0]
    blocks = rows.reshape(200, 3, 3, -1)
    assert np.all(blocks[~seen] == 0) and np.all(np.abs(blocks[seen]).sum(axis=(1, 2)) > 0)
    plan = plan_poses(c, 25, "D", np.random.default_rng(4), candidates=200)
    again = visible_targets(c, kin.rotations(plan.poses))
    assert np.array_equal(plan.visible, again)
    side = plan.sidecar()["targets_seen"]
    assert all(set(s) == {n for n, v in zip(c.tracker.target_names, row) if v} for s, row in zip(side, again))


def test_a_second_round_helps_the_weakest_directions_more_than_random_additions(paper26):
    """20 random poses measured; 6 added by D against 20 random sets of 6: the largest σ over the
    five directions the first round saw worst."""
    kin = kinematics_for(paper26.geometry, paper26.workspace)
    f_ang = random_angles(paper26, 20, np.random.default_rng(5))
    fixed = (f_ang, kin.inverse_poses(f_ang))
    plan = plan_poses(paper26, 6, "D", np.random.default_rng(6), candidates=200, fixed=fixed)
    assert np.array_equal(plan.fixed_poses, f_ang) and len(plan.d_mm) == 6
    pool = random_angles(paper26, 20 * 6, np.random.default_rng(7)).reshape(20, 6, 3)
    all_ang = np.concatenate([f_ang, plan.poses, *pool])
    raw, base, _ = candidate_rows(paper26, all_ang)
    M_fixed = information(raw[:20], np.ones(20))
    lam, V = np.linalg.eigh(M_fixed)
    weak = V[:, :5]

    def worst_sigma(extra):
        M = M_fixed + information(raw[extra], np.ones(len(extra)))
        return float(np.sqrt(np.max(np.einsum("ik,ij,jk->k", weak, np.linalg.inv(M), weak))))

    planned = worst_sigma(np.arange(20, 26))
    randoms = [worst_sigma(np.arange(26 + 6 * k, 32 + 6 * k)) for k in range(20)]
    before = float(np.sqrt(np.max(1 / lam[:5])))
    print(f"weakest-direction σ (tolerance units): first round {before:.3g}, planned {planned:.3g}, "
          f"median of 20 random additions {np.median(randoms):.3g}")
    assert planned < np.median(randoms)
    assert plan.efficiency is not None and 0 < plan.efficiency <= 1


def test_plan_fixed_keeps_the_measured_poses_exactly_and_adds_exactly_n(tmp_path, capsys):
    first = tmp_path / "first.csv"
    assert main(["plan", str(PAPER_CONFIG), "--poses", "16", "--candidates", "80", "--out", str(first), "-q"]) == 0
    second = tmp_path / "second.csv"
    assert main(["plan", str(PAPER_CONFIG), "--poses", "5", "--candidates", "80", "--seed", "2", "--fixed",
                 str(first), "--out", str(second), "-q"]) == 0
    a, b = first.read_text().splitlines(), second.read_text().splitlines()
    assert b[: len(a)] == a and len(b) == len(a) + 5
    assert len(set(b[len(a):]) & set(a)) == 0
    assert "(16 kept, then 5 new)" in capsys.readouterr().out


def test_plan_from_model_designs_at_the_calibrated_machine(tmp_path, capsys):
    c = load_config(PAPER_CONFIG)
    model = ManipulatorModel(c, tuple((k, v) for k, v in TABLE5_GIVEN.items()), source="calibrated")
    path = tmp_path / "model.yaml"
    model.save(path)
    out = tmp_path / "plan.csv"
    assert main(["plan", "--from-model", str(path), "--poses", "16", "--candidates", "60", "--out", str(out),
                 "-q"]) == 0
    t = read_table(out, numeric=["psi_deg", "theta_deg", "phi_deg", "d1_mm", "d2_mm", "d3_mm"])
    ang, d = np.radians(t.matrix(["psi_deg", "theta_deg", "phi_deg"])), t.matrix(["d1_mm", "d2_mm", "d3_mm"])
    from psu_opt.manipulator import load_model

    # The slider values are the calibrated machine's commands for the poses, not the nominal inverse.
    assert np.allclose(d, commands(load_model(path), ang), atol=1e-6)
    assert np.max(np.abs(d - kinematics_for(c.geometry, c.workspace).inverse_poses(ang))) > 0.01
    import json

    assert json.loads((tmp_path / "plan.csv.json").read_text())["designed_at"] == str(path)
    # A config that is not the model's is refused in one line.
    other = config_to_dict(c)
    other["geometry"]["l_mm"] = 281.0
    import yaml

    (tmp_path / "other.yaml").write_text(yaml.safe_dump(other))
    capsys.readouterr()
    assert main(["plan", str(tmp_path / "other.yaml"), "--from-model", str(path), "--poses", "16",
                 "--out", str(tmp_path / "x.csv")]) == 2
    assert "differs from the one" in capsys.readouterr().err


def test_limits_are_checked_once_with_a_clear_error(config_dict, write_config, capsys):
    data = dict(config_dict, limits={"stroke_mm": [400, 300]})
    assert main(["plan", str(write_config(data)), "--poses", "16", "--out", "x.csv"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "limits.stroke_mm: expected [low, high] with low < high" in err
    data = dict(config_dict, limits={"line_of_sight": {"acceptance_deg": 30, "normals": {"T1": [0, 0, 1]}}})
    assert main(["plan", str(write_config(data)), "--poses", "16", "--out", "x.csv"]) == 2
    assert "limits.line_of_sight.normals.T2: required key is missing" in capsys.readouterr().err


def test_candidates_a_calibrated_model_cannot_reach_are_dropped_with_a_warning(monkeypatch, caplog):
    from types import SimpleNamespace

    import psu_opt.design.planner as planner
    from psu_opt.exceptions import InputError, UnreachablePose

    angles = np.arange(30.0).reshape(10, 3)

    def commands(model, ang, allow_outside_workspace=False):
        if len(ang) > 1 or ang[0, 0] in (6.0, 15.0):  # the batch fails on two of them
            raise UnreachablePose("unreachable")
        return ang + 100.0

    monkeypatch.setattr(planner, "commands", commands)
    with caplog.at_level("WARNING", logger="psu_opt.design"):
        kept, d = planner._reachable_by(SimpleNamespace(source="m.yaml"), angles, 5)
    assert len(kept) == 8 and not np.isin(kept[:, 0], [6.0, 15.0]).any() and np.allclose(d, kept + 100.0)
    assert any("2 of 10 candidate poses cannot be reached by m.yaml" in r.getMessage() for r in caplog.records)
    with pytest.raises(InputError, match="only 8 of the candidate poses can be reached"):
        planner._reachable_by(SimpleNamespace(source="m.yaml"), angles, 9)


def test_plan_from_model_counts_the_identifiable_parameters_as_calibrate_does(tmp_path, capsys):
    """A second round's design is for the base set that calibrate identifies (the linear model at the
    nominal machine), not the larger one the Jacobian at the estimate would give by second-order
    effects (80 of 93 against calibrate's 51): the same count, printed with what it counts."""
    from psu_opt.design.planner import workspace_candidates
    from psu_opt.identification import identify
    from psu_opt.measurement import simulate
    from tests.conftest import workspace_poses

    c = load_config(PAPER_CONFIG)  # the full set
    truth = ManipulatorModel(c, tuple(TABLE5_GIVEN.items()))
    fit = identify(c, simulate(c, workspace_poses(c, 30, seed=91), truth.eps, np.random.default_rng(92)), "iterated")
    ang = workspace_candidates(c, 60, np.random.default_rng(0))
    nominal_base = candidate_rows(c, ang)[1]
    second_base = candidate_rows(c, ang, model=fit.model)[1]
    # the same set at the same poses; the fit's own poses may pick another member of a combination
    assert second_base == nominal_base and len(nominal_base) == fit.identifiability.rank
    path = tmp_path / "model.yaml"
    fit.model.save(path)
    assert main(["plan", "--from-model", str(path), "--poses", "16", "--candidates", "60", "--out",
                 str(tmp_path / "p.csv"), "-q"]) == 0
    out = capsys.readouterr().out
    assert (f"({fit.identifiability.rank} identifiable parameters, as calibrate counts them; the Jacobian at the "
            "model's estimate)") in out
