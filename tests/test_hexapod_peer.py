"""The benchmark's classic peer (benchmarks/bench_hexapod_peer.py) is correct: from noise-free
readings of a hexapod with errors it recovers the truth, its Jacobian is the residual's derivative,
and its independent forward solve agrees with psu_opt's exact chain."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location(
    "bench_hexapod_peer", Path(__file__).resolve().parents[1] / "benchmarks" / "bench_hexapod_peer.py")
bp = importlib.util.module_from_spec(_spec)
sys.modules["bench_hexapod_peer"] = bp  # its dataclasses look their module up
_spec.loader.exec_module(bp)


@pytest.fixture(scope="module")
def case():
    return bp.load_case()


def _readings(cfg, cat, values, x):
    from psu_opt.mechanisms import nominal_kinematics
    from psu_opt.measurement import simulate
    d = nominal_kinematics(cfg).inverse_poses(x)
    meas = simulate(cfg, d, cat.vector(values), np.random.default_rng(0), noise_std_mm=0.0)
    return meas.points_array(len(cfg.tracker.target_names))[0], meas.d_mm


def test_the_peer_recovers_a_known_truth_from_noise_free_readings(case):
    """Registration fixed, no target offsets: the peer's 42 parameters are the truth's, to round-off."""
    cfg, cat, mech = case
    cfg = bp.with_estimate(cfg, "fixed")
    rng = np.random.default_rng(1)
    values = {n: float(3 * cat.identification_scale(n) * rng.uniform(-1, 1))
              for n in cat.subset("standard") if not n.startswith("lc_")}
    x = mech.sample_poses(cfg.workspace, 40, np.random.default_rng(2))
    readings, d = _readings(cfg, cat, values, x)
    reg = cfg.tracker.registration
    fit = bp.peer_calibrate(cfg.geometry.base_array(), cfg.geometry.platform_array(), cfg.tracker.targets_array(),
                            readings, d, reg.rotation_array(), reg.translation_array(), "fixed")
    assert fit.status > 0 and fit.rank == 42 and len(fit.free) == 42
    err = max(abs(fit.values[n] - values[n]) for n in fit.free)
    assert err < 1e-8 * 0.1, err
    assert fit.cost < 1e-16


def test_target_offsets_are_absorbed_and_the_base_gauge_is_psu_opts(case):
    """Target offsets and a registration error (``full`` estimated): the fit reproduces every leg
    reading, and its machine in the readings' frame is the truth's rigid motion, so it commands
    held-out poses exactly."""
    cfg, cat, mech = case
    cfg = bp.with_estimate(cfg, "full")
    gauge = tuple(mech.gauge(cfg)["full"])
    rng = np.random.default_rng(3)
    values = {n: float(cat.identification_scale(n) * rng.uniform(-1, 1)) for n in cat.subset("standard")}
    values.update(reg_x=0.3, reg_y=-0.2, reg_z=0.1, reg_a=0.01, reg_b=-0.02, reg_g=0.015)
    x = mech.sample_poses(cfg.workspace, 40, np.random.default_rng(4))
    readings, d = _readings(cfg, cat, values, x)
    reg = cfg.tracker.registration
    fit = bp.peer_calibrate(cfg.geometry.base_array(), cfg.geometry.platform_array(), cfg.tracker.targets_array(),
                            readings, d, reg.rotation_array(), reg.translation_array(), "full", gauge)
    assert fit.rank == len(fit.free) == 42 + 6 - len(gauge)
    assert all(fit.values[g] == 0.0 for g in gauge)
    Rk, pk = fit.poses
    # The leg equations at the measured poses, in the readings' frame, hold exactly.
    Rc = bp.rot_xyz_and_derivatives([fit.values[f"reg_{a}"] for a in "abg"])[0]
    tc = np.array([fit.values[f"reg_{a}"] for a in "xyz"])
    B_seen = fit.machine.B @ Rc.T + tc
    u = pk[:, None] + np.einsum("nij,lj->nli", Rk, fit.machine.P) - B_seen
    assert np.abs(np.linalg.norm(u, axis=2) - fit.machine.dl - d).max() < 1e-9
    # Commanding held-out poses (in the peer's base frame) reaches them, as the tracker sees it
    # through the peer's registration: the true machine is driven, its targets read and referred back.
    truth, T_true = bp.true_machine(cfg, values)
    x_held = mech.sample_poses(cfg.workspace, 20, np.random.default_rng(5))
    R_aim, p_aim = bp.rot_zyx(x_held[:, 3:]), x_held[:, :3].copy()
    # The true machine in the readings' frame: psu_opt's registration error moves the base frame
    # (seen = R_reg base + t_reg), so drive it there.
    from psu_opt.rotation import numeric
    R_reg = numeric.matrix_from_euler_xyz(*np.radians([values["reg_a"], values["reg_b"], values["reg_g"]]))
    t_reg = np.array([values["reg_x"], values["reg_y"], values["reg_z"]])
    truth_seen = bp.LegMachine(truth.B @ R_reg.T + t_reg, truth.P, truth.dl)
    # The peer's pose in its base frame is, in the seen frame, (Rc R, Rc p + tc).
    R_s, p_s = Rc @ R_aim, p_aim @ Rc.T + tc
    q = bp.reached_targets(truth_seen, T_true, fit.machine.inverse(R_aim, p_aim), R_s, p_s)
    got = bp.accuracy(R_aim, p_aim, *bp.kabsch(cfg.tracker.targets_array(), bp.peer_base_from_seen(fit, q)))
    assert got["pos_max"] < 1e-8 and got["rot_max"] < 1e-9


def test_the_analytic_jacobian_and_the_forward_solve(case, monkeypatch):
    cfg, cat, mech = case
    from psu_opt.compensation import predict_frames
    from psu_opt.manipulator import ManipulatorModel
    rng = np.random.default_rng(6)
    values = {n: float(cat.identification_scale(n) * rng.uniform(-1, 1)) for n in cat.subset("standard")}
    truth, T_true = bp.true_machine(cfg, values)
    x = mech.sample_poses(cfg.workspace, 10, np.random.default_rng(7))
    R0, p0 = bp.rot_zyx(x[:, 3:]), x[:, :3].copy()
    d = truth.inverse(R0, p0)
    # The independent forward solve against psu_opt's exact chain and its fitted target frame.
    model = ManipulatorModel(bp.with_estimate(cfg, "fixed"), errors=tuple(values.items()))
    R_ref, p_ref = predict_frames(model, d)
    R_got, p_got = bp.kabsch(cfg.tracker.targets_array(), bp.reached_targets(truth, T_true, d, R0, p0 + 1.0))
    assert np.abs(p_got - p_ref).max() < 1e-9 and np.abs(R_got - R_ref).max() < 1e-12
    # The peer's Jacobian by central differences (``full``, away from zero).
    readings = (bp.reached_targets(truth, T_true, d, R0, p0) - cfg.tracker.registration.translation_array()) \
        @ cfg.tracker.registration.rotation_array()
    reg = cfg.tracker.registration
    args = (cfg.geometry.base_array(), cfg.geometry.platform_array(), cfg.tracker.targets_array(), readings, d,
            reg.rotation_array(), reg.translation_array(), "full", ("dB1_x",))
    captured = {}
    real = bp.least_squares

    def spy(fun, x0, jac, **kw):
        captured.update(fun=fun, jac=jac)
        return real(fun, x0, jac=jac, **kw)

    monkeypatch.setattr(bp, "least_squares", spy)
    bp.peer_calibrate(*args)
    th = np.random.default_rng(8).uniform(-0.1, 0.1, len(bp.peer_names("full")) - 1)
    J = captured["jac"](th)
    h = 1e-6
    fd = np.stack([(captured["fun"](th + h * e) - captured["fun"](th - h * e)) / (2 * h) for e in np.eye(len(th))], 1)
    assert np.abs(J - fd).max() < 1e-6
