"""``psu-opt plan`` for the Gough-Stewart hexapod (issue 26): D, A, E and K over 6-D candidates, the
set-up's limits (leg stroke, joint cones, line of sight, spacing) honoured, the certificate in the
sidecar, ``--fixed`` and ``--from-model``.

The limits, the leg lengths and the joint angles are computed here again in plain NumPy from the
config's numbers, so that a planned pose is checked against the limits as the contract states them
and not as the planner computes them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from threadpoolctl import threadpool_limits

from psu_opt.cli import main
from psu_opt.compensation import commands
from psu_opt.config import config_from_dict, load_config
from psu_opt.design import information, plan_poses
from psu_opt.design.planner import candidate_rows, workspace_candidates
from psu_opt.io import read_table
from psu_opt.manipulator import ManipulatorModel, load_model
from psu_opt.mechanisms import build_catalog, mechanism_of, nominal_kinematics

ROOT = Path(__file__).resolve().parents[1]
HEXAPOD = ROOT / "configs" / "hexapod.yaml"
POSE_COLUMNS = ["px_mm", "py_mm", "pz_mm", "rx_deg", "ry_deg", "rz_deg"]
LEG_COLUMNS = [f"d{i}_mm" for i in range(1, 7)]
#: Nests facing the tracker at the workspace's centre pose (platform axes): with an acceptance of
#: 8 deg each target is out of sight over about half the workspace.
NORMALS = {"T1": [-0.9508, 0.2905, -0.1075], "T2": [-0.9553, 0.2719, -0.1163], "T3": [-0.9308, 0.3476, -0.1134]}
#: Limits that each cut into the workspace (over it the legs span 457..603 mm, the largest base
#: cone angle 20..31 deg and platform cone angle 21..37 deg).
LIMITS = {"stroke_mm": [490.0, 590.0], "joint_cone_deg": {"base": 27.0, "platform": 33.0},
          "line_of_sight": {"acceptance_deg": 8.0, "normals": NORMALS}, "min_spacing_deg": 3.0}


@pytest.fixture(autouse=True)
def one_thread():
    # as the CLI runs: BLAS on one thread (small products on a shared machine)
    with threadpool_limits(limits=1):
        yield


@pytest.fixture(scope="module")
def raw():
    return yaml.safe_load(HEXAPOD.read_text())


@pytest.fixture(scope="module")
def hexcfg():
    return load_config(HEXAPOD)


@pytest.fixture(scope="module")
def limited(raw):
    return config_from_dict({**raw, "limits": LIMITS})


#: A smaller error set (every leg's zero and base joint height) for the conic criteria: Clarabel's
#: A-design over the 45 parameters of ``standard`` takes about 15 s of CPU here (a 90 x 90 PSD block).
SMALL_SET = [f"dl{i}" for i in range(1, 7)] + [f"dB{i}_z" for i in range(2, 7)]


@pytest.fixture(scope="module")
def limited_small(raw):
    return config_from_dict({**raw, "limits": LIMITS, "identification": {"parameters": SMALL_SET}})


# ---- independent NumPy ------------------------------------------------------------------------

def rot_zyx(r):
    """(N, 3) (rx, ry, rz) rad -> (N, 3, 3) Rz Ry Rx."""
    out = []
    for a, b, c in np.atleast_2d(r):
        Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
        Rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
        out.append(Rz @ Ry @ Rx)
    return np.array(out)


def legs(raw, x):
    """(N, 6, 3) leg vectors p + R P_i - B_i of poses x (N, 6) in mm and rad."""
    B, P = np.array(raw["geometry"]["base_joints_mm"]), np.array(raw["geometry"]["platform_joints_mm"])
    R = rot_zyx(x[:, 3:])
    return x[:, None, :3] + np.einsum("nij,lj->nli", R, P) - B


def cone_angles_deg(raw, x):
    """(base, platform) (N, 6): each leg's angle from the base +z, and from the platform's -z seen
    from the platform joint (the default joint axes)."""
    q = legs(raw, x)
    n = q / np.linalg.norm(q, axis=2, keepdims=True)
    R = rot_zyx(x[:, 3:])
    base = np.degrees(np.arccos(np.clip(n[:, :, 2], -1, 1)))
    minus_z_platform = -R[:, :, 2]  # the platform's -z in base axes
    plat = np.degrees(np.arccos(np.clip(np.einsum("nli,ni->nl", -n, minus_z_platform), -1, 1)))
    return base, plat


def seen(raw, x, acceptance_deg):
    """(N, 3) whether the beam from each target to the tracker is within the acceptance angle of its
    nest's normal."""
    R = rot_zyx(x[:, 3:])
    tracker = np.array(raw["tracker"]["registration"]["translation_mm"], dtype=float)
    out = []
    for t in ("T1", "T2", "T3"):
        pos = x[:, :3] + R @ np.array(raw["tracker"]["targets_mm"][t], dtype=float)
        normal = R @ (np.array(NORMALS[t]) / np.linalg.norm(NORMALS[t]))
        beam = tracker - pos
        out.append(np.einsum("ni,ni->n", normal, beam) / np.linalg.norm(beam, axis=1)
                   >= np.cos(np.radians(acceptance_deg)))
    return np.array(out).T


def inside_box(raw, x):
    lo, hi = np.array([raw["workspace"][k] for k in POSE_COLUMNS], dtype=float).T
    out = np.concatenate([x[:, :3], np.degrees(x[:, 3:])], axis=1)
    return np.all((out >= lo - 1e-9) & (out <= hi + 1e-9), axis=1)


def geodesic_deg(Ra, Rb):
    return np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)))


def log_dets(config, designs):
    """log det of the tolerance-scaled information of each design (a list of (N, 6) poses; the targets
    the tracker sees), all in the base set of their union; -inf where a design does not determine it."""
    poses = np.concatenate(designs)
    vis = mechanism_of(config).visible_targets(config, nominal_kinematics(config).pose_frames(poses))
    rows, base, _ = candidate_rows(config, poses, visible=vis)
    out, start = [], 0
    for x in designs:
        sign, value = np.linalg.slogdet(information(rows[start:start + len(x)], np.ones(len(x))))
        out.append(value if sign > 0 else -np.inf)
        start += len(x)
    return np.array(out)


# ---- the planner --------------------------------------------------------------------------------

@pytest.mark.parametrize("criterion, small", [("D", False), ("D", True), ("A", True), ("E", True), ("K", True)])
def test_each_criterion_gives_n_distinct_reachable_poses_within_binding_limits(limited, limited_small, raw,
                                                                              criterion, small):
    config, n, candidates = (limited_small, 12, 60) if small else (limited, 16, 100)
    plan = plan_poses(config, n, criterion, np.random.default_rng(1), candidates=candidates)
    x = plan.poses
    assert x.shape == (n, 6) and plan.d_mm.shape == (n, 6)
    assert len({tuple(r) for r in np.round(x, 9)}) == n
    assert inside_box(raw, x).all()
    # reachable: the leg lengths are the closed form's, and the nominal machine reaches the pose
    np.testing.assert_allclose(plan.d_mm, np.linalg.norm(legs(raw, x), axis=2), atol=1e-9)
    assert nominal_kinematics(config).reachable_poses(x).all()
    # the limits, as the contract states them
    assert np.all((plan.d_mm >= 490.0) & (plan.d_mm <= 590.0))
    base, plat = cone_angles_deg(raw, x)
    assert base.max() <= 27.0 and plat.max() <= 33.0
    vis = seen(raw, x, 8.0)
    np.testing.assert_array_equal(plan.visible, vis)
    assert vis.any(axis=1).all()  # no planned pose where the tracker sees no target
    R = rot_zyx(x[:, 3:])
    assert min(geodesic_deg(R[i], R[j]) for i in range(n) for j in range(i)) >= 3.0
    # the certificate says what the solver did
    side = json.loads(json.dumps(plan.sidecar()))
    design = side["approximate_design"]
    assert side["criterion"] == criterion and side["poses"] == n and side["candidates"] == candidates
    assert design["solver"] in ("fast-D", "CLARABEL", "SCS") and isinstance(design["status"], str)
    assert design["fallback"] == plan.design.fallback and (design["fallback"] is None) == (plan.fallback is None)
    assert 0 < design["certified_efficiency"] <= 1 + 1e-9 and design["bound"]["criterion"] == criterion
    assert np.isfinite(design["bound"]["value"]) and design["rounds"] >= 1 and design["working_set"] >= 1
    assert side["limits"] == mechanism_of(config).limits_to_dict(config)
    assert side["targets_seen"] == [[t for t, v in zip(("T1", "T2", "T3"), row) if v] for row in vis]
    assert len(side["base_parameters"]) == len(plan.base) == (14 if small else 45)
    # the planned design beats the planner's random sets of the same N from the same candidates
    assert plan.value > np.median(plan.random_values)
    assert plan.condition < np.median(plan.random_condition)
    print(f"{criterion}: {design['solver']} {design['status']}, certified {design['certified_efficiency']:.4f}; "
          f"criterion {plan.value:.4g} against the random median {np.median(plan.random_values):.4g}")


def test_the_limits_were_binding(hexcfg, raw):
    """Without the limits the same plan breaks them: each one cut into what the planner would take."""
    free = plan_poses(hexcfg, 16, "D", np.random.default_rng(1), candidates=100)
    base, plat = cone_angles_deg(raw, free.poses)
    broken = {"stroke": not np.all((free.d_mm >= 490.0) & (free.d_mm <= 590.0)),
              "base cone": base.max() > 27.0, "platform cone": plat.max() > 33.0,
              "line of sight": not seen(raw, free.poses, 8.0).all()}
    print(broken)
    assert all(broken.values())


def test_the_d_optimal_plan_beats_random_poses_of_the_same_n(limited):
    """log det of the planned poses' information against 20 seeded random designs of the same N,
    each drawn within the same limits (workspace_candidates), in the same base parameters."""
    n = 16
    plan = plan_poses(limited, n, "D", np.random.default_rng(1), candidates=100)
    rng = np.random.default_rng(7)
    values = log_dets(limited, [plan.poses] + [workspace_candidates(limited, n, rng) for _ in range(20)])
    planned, randoms = values[0], values[1:]
    print(f"log det: planned {planned:.2f}, random median {np.median(randoms):.2f}, best {max(randoms):.2f}")
    assert planned > np.median(randoms) and planned > max(randoms)


def _model_with_errors(config, source="calibrated", dl_mm=None):
    """A hexapod model with tolerance-sized errors of the ``standard`` set (seeded), optionally every
    leg's zero error ``dl_mm``."""
    cat = build_catalog(config)
    rng = np.random.default_rng(3)
    errors = {n: float(rng.uniform(-1, 1) * cat.identification_scale(n)) for n in cat.subset("standard")}
    if dl_mm is not None:
        errors.update({f"dl{i}": dl_mm for i in range(1, 7)})
    return ManipulatorModel(config, tuple(errors.items()), source=source)


def test_from_model_keeps_the_stroke_at_the_models_commands(raw, caplog):
    """Candidates are drawn within the limits at the nominal commands; at a model whose legs read
    15 mm more (dl = -15 mm) the planned commands still keep the stroke, the candidates that break
    it there dropped with a warning."""
    c = config_from_dict({**raw, "limits": {"stroke_mm": [490.0, 590.0]}})
    model = _model_with_errors(c, dl_mm=-15.0)
    with caplog.at_level("WARNING", logger="psu_opt.design"):
        plan = plan_poses(c, 16, "D", np.random.default_rng(1), candidates=100, model=model)
    np.testing.assert_allclose(plan.d_mm, commands(model, plan.poses, allow_outside_workspace=True), atol=1e-9)
    assert np.all((plan.d_mm >= 490.0) & (plan.d_mm <= 590.0))
    dropped = [r.getMessage() for r in caplog.records if "break the limits at the commands of" in r.getMessage()]
    assert len(dropped) == 1 and dropped[0].endswith("candidate poses break the limits at the commands of "
                                                     "calibrated and were dropped")
    # Too few candidates left is one line naming the limits.
    from psu_opt.exceptions import InputError
    with pytest.raises(InputError, match=r"limits: only \d+ of the candidate poses keep these limits at the "
                                         r"commands of calibrated; 16 poses were asked for"):
        plan_poses(c, 16, "D", np.random.default_rng(1), candidates=100, model=_model_with_errors(c, dl_mm=-80.0))


# ---- the command ----------------------------------------------------------------------------------

def _rows(path):
    return Path(path).read_text().splitlines()


def test_plan_writes_the_hexapods_columns_and_fixed_keeps_the_measured_rows_first(tmp_path, capsys):
    first, second = tmp_path / "first.csv", tmp_path / "second.csv"
    assert main(["plan", str(HEXAPOD), "--poses", "12", "--candidates", "60", "--out", str(first), "-q"]) == 0
    a = _rows(first)
    assert a[0] == ",".join(POSE_COLUMNS + LEG_COLUMNS) and len(a) == 13
    side = json.loads((tmp_path / "first.csv.json").read_text())
    assert side["poses"] == 12 and side["kept_poses"] == 0 and side["designed_at"] == "the nominal machine"
    assert side["approximate_design"]["solver"] == "fast-D" and side["approximate_design"]["status"] == "certified"
    t = read_table(first, numeric=POSE_COLUMNS + LEG_COLUMNS)
    x = mechanism_of(load_config(HEXAPOD)).poses_from_output(t.matrix(POSE_COLUMNS))
    np.testing.assert_allclose(t.matrix(LEG_COLUMNS), nominal_kinematics(load_config(HEXAPOD)).inverse_poses(x),
                               atol=1e-8)
    assert main(["plan", str(HEXAPOD), "--poses", "4", "--candidates", "60", "--seed", "2", "--fixed", str(first),
                 "--out", str(second), "-q"]) == 0
    b = _rows(second)
    assert b[: len(a)] == a and len(b) == len(a) + 4 and not set(b[len(a):]) & set(a)
    assert "(12 kept, then 4 new)" in capsys.readouterr().out
    assert json.loads((tmp_path / "second.csv.json").read_text())["kept_poses"] == 12
    # A kept file of leg lengths alone: its poses are the nominal forward position's.
    legs_only = tmp_path / "legs.csv"
    legs_only.write_text("\n".join(",".join(r.split(",")[6:]) for r in a) + "\n")
    third = tmp_path / "third.csv"
    assert main(["plan", str(HEXAPOD), "--poses", "4", "--candidates", "60", "--seed", "2", "--fixed",
                 str(legs_only), "--out", str(third), "-q"]) == 0
    kept = read_table(third, numeric=POSE_COLUMNS + LEG_COLUMNS)
    np.testing.assert_allclose(kept.matrix(POSE_COLUMNS)[:12], t.matrix(POSE_COLUMNS), atol=1e-7)
    np.testing.assert_array_equal(kept.matrix(LEG_COLUMNS)[:12], t.matrix(LEG_COLUMNS))


def test_plan_from_model_designs_at_the_calibrated_hexapod(tmp_path, hexcfg, capsys):
    path = tmp_path / "model.yaml"
    _model_with_errors(hexcfg).save(path)
    out = tmp_path / "plan.csv"
    assert main(["plan", "--from-model", str(path), "--poses", "12", "--candidates", "60", "--out", str(out),
                 "-q"]) == 0
    assert "the Jacobian at the model's estimate" in capsys.readouterr().out
    t = read_table(out, numeric=POSE_COLUMNS + LEG_COLUMNS)
    x = mechanism_of(hexcfg).poses_from_output(t.matrix(POSE_COLUMNS))
    d = t.matrix(LEG_COLUMNS)
    # the leg lengths are the calibrated machine's commands for the poses, not the nominal inverse
    np.testing.assert_allclose(d, commands(load_model(path), x, allow_outside_workspace=True), atol=1e-6)
    assert np.max(np.abs(d - nominal_kinematics(hexcfg).inverse_poses(x))) > 0.01
    side = json.loads((tmp_path / "plan.csv.json").read_text())
    assert side["designed_at"] == str(path) and side["approximate_design"]["solver"]
    # --fixed at the model: kept rows first, exactly as read
    again = tmp_path / "again.csv"
    assert main(["plan", "--from-model", str(path), "--poses", "3", "--candidates", "60", "--seed", "5",
                 "--fixed", str(out), "--out", str(again), "-q"]) == 0
    a, b = _rows(out), _rows(again)
    assert b[: len(a)] == a and len(b) == len(a) + 3


# ---- rounding (mechanism-independent; the hexapod's line of sight leaves many candidates blind) ----

def _synthetic_rows(rng, K=40, m=3, r=8, deficient=10, missing=4):
    """Candidate rows; the first ``deficient`` candidates miss the last ``missing`` directions."""
    rows = rng.normal(size=(K, m, r))
    rows[:deficient, :, r - missing:] = 0.0
    return rows


def test_rounding_never_picks_a_blind_candidate_where_others_are_left():
    from psu_opt.design.criteria import criterion_value
    from psu_opt.design.rounding import round_design

    rng = np.random.default_rng(0)
    rows = rng.normal(size=(30, 3, 6))
    rows[:12] = 0.0  # no target in sight
    weights = np.r_[np.full(12, 1.0), np.full(18, 0.1)]  # K's weights may favour them: they are arbitrary
    for criterion in ("D", "A", "E", "K"):
        chosen = round_design(rows, weights / weights.sum(), 5, criterion, shortlist=10)
        assert len(set(chosen)) == 5 and np.all(chosen >= 12), criterion
        assert np.isfinite(criterion_value(information(rows, np.isin(np.arange(30), chosen) * 1.0), criterion))


def test_a_singular_k_rounding_starts_from_the_d_optimal_poses_and_says_so(caplog):
    import psu_opt.design.planner as planner
    from psu_opt.design.criteria import criterion_value
    from psu_opt.design.rounding import round_design

    rng = np.random.default_rng(1)
    raw = _synthetic_rows(rng)
    rows = planner.criterion_rows(raw, "K")
    weights = np.r_[np.full(10, 1.0), np.full(30, 1e-3)]
    weights /= weights.sum()
    first = round_design(rows, weights, 5, "K", shortlist=24)
    assert not np.isfinite(criterion_value(information(rows, np.isin(np.arange(40), first) * 1.0), "K"))
    design = planner.ApproximateDesign(weights, None, 0.5, "CLARABEL", "optimal", None, 1, 40)
    with caplog.at_level("WARNING", logger="psu_opt.design"):
        chosen, noted = planner._round_from_d(raw, rows, weights, np.arange(40), np.array([], dtype=int), 5, "K",
                                              24, None, design)
    M = information(rows, np.isin(np.arange(40), chosen) * 1.0)
    assert len(set(chosen)) == 5 and np.isfinite(criterion_value(M, "K"))
    assert noted.fallback == ("rounding: the 5 largest K weights left the information matrix singular; the "
                              "exchanges started from the D-optimal 5 poses")
    assert noted.solver == "CLARABEL" and noted.status == "optimal"
    assert any("started from the D-optimal 5 poses" in r.getMessage() for r in caplog.records)


def test_a_second_round_at_a_hexapod_calibrated_from_simulated_readings(tmp_path, hexcfg, capsys):
    """plan -> simulated readings -> identify -> plan --from-model --fixed: the kept poses first,
    the new ones the model's commands, designed for the base set that calibrate identified."""
    from psu_opt.identification import identify
    from psu_opt.measurement import simulate

    first = tmp_path / "first.csv"
    assert main(["plan", str(HEXAPOD), "--poses", "20", "--candidates", "60", "--seed", "9", "--out", str(first),
                 "-q"]) == 0
    truth = _model_with_errors(hexcfg)
    t = read_table(first, numeric=POSE_COLUMNS + LEG_COLUMNS)
    fit = identify(hexcfg, simulate(hexcfg, t.matrix(LEG_COLUMNS), truth.eps, np.random.default_rng(4)))
    path = tmp_path / "calibrated.yaml"
    fit.model.save(path)
    capsys.readouterr()
    second = tmp_path / "second.csv"
    assert main(["plan", "--from-model", str(path), "--poses", "6", "--candidates", "60", "--fixed", str(first),
                 "--out", str(second), "-q"]) == 0
    assert f"({fit.identifiability.rank} identifiable parameters, as calibrate counts them" in capsys.readouterr().out
    a, b = _rows(first), _rows(second)
    assert b[: len(a)] == a and len(b) == len(a) + 6
    new = read_table(second, numeric=POSE_COLUMNS + LEG_COLUMNS)
    x = mechanism_of(hexcfg).poses_from_output(new.matrix(POSE_COLUMNS)[20:])
    np.testing.assert_allclose(new.matrix(LEG_COLUMNS)[20:], commands(load_model(path), x,
                                                                      allow_outside_workspace=True), atol=1e-6)
    side = json.loads((tmp_path / "second.csv.json").read_text())
    assert side["kept_poses"] == 20 and side["designed_at"] == str(path)
    assert side["planned_design"]["against"] == "any 6 poses added to the 20 kept ones"


# ---- the K design's SDP (issue 26: Clarabel failed at its first step on the 45 parameters) -------

def test_the_hexapods_k_design_certifies_near_its_target(raw):
    """cond M* of the tolerance-scaled base information is ~6e6 here (~5e7 for the 45 parameters at
    300 candidates): in the unscaled SDP, s I <= M <= I, s* = 1/cond M* is at the solvers' tolerance
    and the design stops short of the target (99.4% here; 7% for the 45 parameters, SCS after
    Clarabel failed). Whitened, the same SDP certifies at the target; the unscaled form, which the
    3-PSU&S keeps, stays available and the two agree on the optimum to within the certificates."""
    from psu_opt.design.planner import TARGET_EFFICIENCY, approximate_design, criterion_rows

    config = config_from_dict({**raw, "identification": {"parameters": SMALL_SET}})
    assert mechanism_of(config).k_design_whitened and not mechanism_of(load_config(ROOT / "configs" /
                                                                                 "paper_3psu_s.yaml")).k_design_whitened
    plan = plan_poses(config, 12, "K", np.random.default_rng(1), candidates=100)
    design = plan.design
    assert design.efficiency >= TARGET_EFFICIENCY
    assert design.solver == "CLARABEL" and design.status == "optimal" and design.fallback is None
    side = json.loads(json.dumps(plan.sidecar()))["approximate_design"]
    assert side["certified_efficiency"] >= TARGET_EFFICIENCY and side["status"] == "optimal"
    # the bound is a lower bound on cond M*, below the design's own cond and within 0.1% of it
    rows = criterion_rows(candidate_rows(config, workspace_candidates(config, 100, np.random.default_rng(1)))[0],
                          "K")
    lam = np.linalg.eigvalsh(information(rows, design.weights))
    assert design.certificate.bound <= lam[-1] / lam[0] <= design.certificate.bound / TARGET_EFFICIENCY
    # the unscaled form is the same problem: its design is no better than the certified bound allows
    plain = approximate_design(rows, "K", whitened_k=False)
    lam_plain = np.linalg.eigvalsh(information(rows, plain.weights))
    assert lam_plain[-1] / lam_plain[0] >= design.certificate.bound
