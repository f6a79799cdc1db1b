"""Nominal kinematics: round trips, Eq. (38) versus Eq. (1), Jacobians versus AD and FD."""

import math

import numpy as np
import pytest

from psu_opt.exceptions import ChainNotClosed, InputError, UnreachablePose
from psu_opt.rotation import numeric
from psu_opt.rotation import wrap_deg
from tests.conftest import random_angles


def _cayley_np(w):
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    return np.eye(3) + 4.0 / (4.0 + w @ w) * (W + W @ W / 2)


@pytest.mark.parametrize("margin", [0.0, 10.0])
def test_inverse_then_forward_is_identity(cfg, kin, margin):
    rng = np.random.default_rng(1234)
    ang = random_angles(cfg, 1500, rng, margin)
    R = kin.rotations(ang)
    d = kin.inverse(R)
    R_back = kin.forward(d)
    assert numeric.geodesic_angle(R, R_back).max() < 1e-9
    # The angles too. psi's error is ill-conditioned at small tilt (1/sin(theta)), so what the
    # pose fixes is the azimuth error times sin(theta).
    a_back = kin.angles_of(R_back)
    dpsi = np.radians(wrap_deg(np.degrees(a_back[:, 0] - ang[:, 0])))
    assert np.abs(dpsi * np.sin(ang[:, 1])).max() < 1e-9
    assert np.abs(a_back[:, 1] - ang[:, 1]).max() < 1e-9
    assert np.abs(np.radians(wrap_deg(np.degrees(a_back[:, 2] - ang[:, 2])))).max() < 1e-9


def test_symbolic_and_numpy_rotations_agree(kin):
    rng = np.random.default_rng(5)
    ang = rng.uniform([-np.pi, 0, -np.pi], [np.pi, 1.5, np.pi], size=(200, 3))
    assert np.abs(kin.rotations(ang) - numeric.matrix_from_angles(ang)).max() < 1e-14
    R = numeric.matrix_from_angles(ang)
    assert np.abs(kin.angles_of(R) - numeric.angles_from_matrix(R)).max() < 1e-12


def test_eq38_inverts_eq1_except_at_zero_tilt():
    rng = np.random.default_rng(7)
    ang = rng.uniform([-np.pi, 1e-4, -np.pi], [np.pi, np.pi - 1e-3, np.pi], size=(2000, 3))
    R = numeric.matrix_from_angles(ang)
    back = numeric.angles_from_matrix(R)
    diff = (back - ang + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(diff).max() < 1e-9
    # The literal Eq. (38): theta = acos(R33), psi = atan(R23/R13), phi = psi - atan(R32 / R31)
    # with the quadrant taken by atan2 as in PAPER_NOTES sec. 2. It agrees with ours for theta > 0.
    lit = np.stack([np.arctan2(R[:, 1, 2], R[:, 0, 2]), np.arccos(R[:, 2, 2]),
                    np.arctan2(R[:, 1, 2], R[:, 0, 2]) + np.arctan2(R[:, 2, 1], -R[:, 2, 0])], axis=1)
    diff_lit = (lit - back + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(diff_lit).max() < 1e-6  # acos loses precision near theta = 0
    # At theta = 0, R = Rz(phi): psi is undefined. We return psi = 0 and still recover phi,
    # so R is reproduced; the literal Eq. (38) would give phi = atan2(0, 0) = 0 there.
    phi = rng.uniform(-np.pi, np.pi, 50)
    R0 = numeric.matrix_from_angles(np.stack([rng.uniform(-np.pi, np.pi, 50), np.zeros(50), phi], axis=1))
    back0 = numeric.angles_from_matrix(R0)
    assert np.all(back0[:, 0] == 0.0) and np.all(back0[:, 1] == 0.0)
    assert np.abs((back0[:, 2] - phi + np.pi) % (2 * np.pi) - np.pi).max() < 1e-12
    assert np.abs(numeric.matrix_from_angles(back0) - R0).max() < 1e-14


def test_inverse_matches_paper_closed_form(cfg, kin):
    """Eq. (3) written out as printed (d1 with M1, d2 with M2, d3 with M3)."""
    a, b, l, h, h0 = 160.0, 216.0, 280.0, 567.0, 75.0
    s3 = math.sqrt(3)
    poses = np.radians([[35, 15, 60], [15, 10, 20], [345, 20, 40], [120, 25, -40], [0, 0, -30]])
    R = numeric.matrix_from_angles(poses)
    for Rk, d in zip(R, kin.inverse_poses(poses)):
        (R11, R12, R13), (R21, R22, R23), (R31, R32, R33) = Rk
        M1 = math.sqrt(l**2 - (h0 * R13 + a * R11 - b) ** 2 - (h0 * R23 + a * R21) ** 2)
        M2 = math.sqrt(l**2 - (h0 * R13 - a * R11 / 2 + s3 * a * R12 / 2 + b / 2) ** 2
                       - (h0 * R23 - a * R21 / 2 + s3 * a * R22 / 2 - s3 * b / 2) ** 2)
        M3 = math.sqrt(l**2 - (h0 * R13 - a * R11 / 2 - s3 * a * R12 / 2 + b / 2) ** 2
                       - (h0 * R23 - a * R21 / 2 - s3 * a * R22 / 2 + s3 * b / 2) ** 2)
        d_paper = [h + h0 * R33 + a * R31 - M1,
                   h + h0 * R33 - a * R31 / 2 + s3 * a * R32 / 2 - M2,
                   h + h0 * R33 - a * R31 / 2 - s3 * a * R32 / 2 - M3]
        assert np.allclose(d, d_paper, atol=1e-10, rtol=0)


def test_unreachable_pose_is_named(kin):
    # Table 2 pose II (phi = 120 deg) puts A_i 327 mm from B_i horizontally: legs of 280 mm cannot reach.
    with pytest.raises(UnreachablePose, match=r"row 7 \(psi=45\.0000, theta=20\.0000, phi=120\.0000 deg\) is unreachable: leg") as err:
        kin.inverse_poses(np.radians([[45, 20, 120]]), labels=["row 7"])
    assert (err.value.pose, err.value.index) == ("row 7", 0) and not isinstance(err.value, InputError)
    assert np.allclose(np.degrees(err.value.values), [45, 20, 120])
    assert not kin.reachable(numeric.matrix_from_angles(np.radians([[45, 20, 120]])))[0]


def test_forward_reports_non_convergence(kin):
    with pytest.raises(ChainNotClosed, match=r"pose 1 \(d = 100\.0000, 900\.0000, 400\.0000 mm\): forward position did not converge") as err:
        kin.forward(np.array([[380.0, 380.0, 380.0], [100.0, 900.0, 400.0]]))
    assert (err.value.pose, err.value.index, err.value.values) == ("pose 1", 1, (100.0, 900.0, 400.0))
    # Readings no slider can take are bad input, not a failed solve.
    with pytest.raises(InputError, match="slider readings beyond any reachable position"):
        kin.forward(np.array([[380.0, np.nan, 380.0]]))


def test_omega_map_matches_automatic_differentiation(cfg, kin):
    """K (screw theory) against the CasADi AD Jacobian of d(Cay(omega) R) at omega = 0."""
    import casadi as cs
    rng = np.random.default_rng(11)
    R = kin.rotations(random_angles(cfg, 60, rng, 5.0))
    _, _, K = kin.jacobians_at(R)
    om = cs.SX.sym("om", 3)
    r9 = cs.SX.sym("r", 9)
    jac = cs.Function("ik_jac", [r9, om], [cs.jacobian(kin.ik_perturbed(r9, om), om)])
    for k in range(len(R)):
        J_ad = np.array(jac(R[k].reshape(9), np.zeros(3)))
        # Both are exact derivatives: they may differ only by round-off, relative to |K|.
        assert np.abs(J_ad - K[k]).max() < 1e-10 * np.abs(K[k]).max()


def test_twist_from_dd_matches_forward_finite_differences(cfg, kin):
    """$t = Jx^-1 Jrho dd versus central differences of the forward position.

    With step h = 1e-3 mm the truncation error is O(h^2 |d^3 R / dd^3|) ~ 1e-6 h^2 and the round-off
    of two forward solves converged to 1e-11 mm is ~ 1e-11 / h times |K^-1| ~ 1e-10 rad/mm;
    so 1e-6 relative is a safe bound that a wrong row or sign would break by orders of magnitude.
    """
    rng = np.random.default_rng(12)
    R = kin.rotations(random_angles(cfg, 20, rng))
    d = kin.inverse(R)
    T = kin.twist_from_dd(R)
    origin = lambda Rs: cfg.geometry.h_mm * np.array([0, 0, 1.0]) + cfg.geometry.h0_mm * Rs[:, :, 2]
    h = 1e-3
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        Rp, Rm = kin.forward(d + e, seed_R=R), kin.forward(d - e, seed_R=R)
        M = Rp @ np.swapaxes(Rm, 1, 2)
        omega = np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], 1) / 2 / (2 * h)
        v = (origin(Rp) - origin(Rm)) / (2 * h)
        fd = np.concatenate([v, omega], axis=1)
        scale = np.abs(T[:, :, j]).max(axis=1, keepdims=True)
        assert np.abs(fd - T[:, :, j]).max() / scale.min() < 1e-6


def test_dd_from_twist_matches_inverse_automatic_differentiation(cfg, kin):
    """dd = Jrho_a^-1 Jxa $t for a feasible twist equals the AD derivative of Eq. (3)."""
    import casadi as cs
    rng = np.random.default_rng(13)
    R = kin.rotations(random_angles(cfg, 30, rng))
    D = kin.dd_from_twist(R)
    om = cs.SX.sym("om", 3)
    r9 = cs.SX.sym("r", 9)
    jac = cs.Function("ik_jac", [r9, om], [cs.jacobian(kin.ik_perturbed(r9, om), om)])
    for k in range(len(R)):
        w = R[k][:, 2]
        G = np.vstack([-cfg.geometry.h0_mm * np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]), np.eye(3)])
        J_ad = np.array(jac(R[k].reshape(9), np.zeros(3)))
        assert np.abs(D[k] @ G - J_ad).max() < 1e-10 * np.abs(J_ad).max()
        # And the two Jacobians are mutually inverse on feasible twists.
        T = kin.twist_from_dd(R[k:k + 1])[0]
        assert np.abs(D[k] @ T - np.eye(3)).max() < 1e-10


def test_condition_number_flags_torsion_singularity(kin):
    R = numeric.matrix_from_angles(np.radians([[30, 15, -40], [0, 0, 0.0]]))
    c = kin.condition_number(R)
    assert c[0] < 20 and c[1] > 1e8


# ---- each formula once: the symbolic and numeric twins, the origin, the sampler, reachability ----

def _sx_value(expr, *args):
    """Evaluate an SX expression of the symbols ``args`` (pairs of (symbol, value))."""
    import casadi as cs
    f = cs.Function("f", [s for s, _ in args], [expr])
    return np.asarray(f(*[v for _, v in args]))


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_an_elementary_rotation_is_one_formula_in_both_representations(axis):
    import casadi as cs
    from psu_opt.rotation import numeric, symbolic
    rng = np.random.default_rng(11)
    angles = rng.uniform(-np.pi, np.pi, 20)
    a = cs.SX.sym("a")
    batch = numeric.matrix_from_angle(axis, angles)
    assert batch.shape == (20, 3, 3)
    for k, x in enumerate(angles):
        one = numeric.matrix_from_angle(axis, float(x))
        assert one.shape == (3, 3)
        assert np.array_equal(one, batch[k])
        assert np.abs(_sx_value(symbolic.matrix_from_angle(axis, a), (a, x)) - one).max() < 1e-15
    # A rotation about the axis leaves the axis fixed and is proper.
    e = np.eye(3)["xyz".index(axis)]
    assert np.abs(batch @ e - e).max() < 1e-15
    assert np.abs(np.linalg.det(batch) - 1).max() < 1e-14
    with pytest.raises(ValueError, match="axis must be 'x', 'y' or 'z'"):
        numeric.matrix_from_angle("w", 0.1)
    with pytest.raises(ValueError, match="axis must be 'x', 'y' or 'z'"):
        symbolic.matrix_from_angle("w", a)


def test_the_symbolic_and_numeric_rotation_modules_carry_the_same_names_and_agree():
    import casadi as cs
    from psu_opt.rotation import numeric, symbolic
    shared = {n for n in dir(symbolic) if not n.startswith("_") and callable(getattr(symbolic, n))
              and getattr(getattr(symbolic, n), "__module__", "") == symbolic.__name__}
    numeric_names = {n for n in dir(numeric) if not n.startswith("_")}
    # Every symbolic form has its numeric twin, except the SX-only layout helpers and the error vector.
    assert shared - numeric_names == {"r9_from_matrix", "matrix_from_r9", "vee_rotation_error"}
    rng = np.random.default_rng(12)
    ang = rng.uniform([-np.pi, 0, -np.pi], [np.pi, 1.5, np.pi], size=(30, 3))
    s = cs.SX.sym("s", 3)
    for k in range(len(ang)):
        R = numeric.matrix_from_angles(ang[k:k + 1])[0]
        assert np.abs(_sx_value(symbolic.matrix_from_angles(s), (s, ang[k])) - R).max() < 1e-14
        assert np.abs(_sx_value(symbolic.matrix_from_euler_xyz(s[0], s[1], s[2]), (s, ang[k]))
                      - numeric.matrix_from_euler_xyz(*ang[k])).max() < 1e-14
        assert np.abs(_sx_value(symbolic.skew(s), (s, ang[k])) - numeric.skew(ang[k])).max() == 0
        assert np.abs(_sx_value(symbolic.cayley(s), (s, ang[k])) - numeric.cayley(ang[k])).max() < 1e-14
        M = cs.SX.sym("M", 3, 3)
        assert np.abs(_sx_value(symbolic.vee(M), (M, R)).ravel() - numeric.vee(R[None])[0]).max() < 1e-15
        assert np.abs(_sx_value(symbolic.angles_from_matrix(M), (M, R)).ravel()
                      - numeric.angles_from_matrix(R)[0]).max() < 1e-14


def test_platform_origin_is_one_formula_for_sx_and_numpy(cfg, kin):
    import casadi as cs
    from psu_opt.mechanisms.psu_s.kinematics import platform_origin
    rng = np.random.default_rng(13)
    R = kin.rotations(random_angles(cfg, 25, rng))
    g = cfg.geometry
    p = platform_origin(g, R)
    assert p.shape == (25, 3)
    assert np.abs(p - (np.array([0, 0, g.h_mm]) + g.h0_mm * R[:, :, 2])).max() < 1e-12
    assert np.array_equal(platform_origin(g, R[3]), p[3])
    M = cs.SX.sym("M", 3, 3)
    assert np.array_equal(_sx_value(platform_origin(g, M), (M, R[3])).ravel(), p[3])


@pytest.mark.parametrize("margin", [0.0, 12.0])
def test_the_workspace_sampler_draws_through_the_given_generator(cfg, margin):
    from psu_opt.mechanisms.psu_s.workspace import uniform_workspace_angles
    lo, hi = cfg.workspace.bounds_rad(margin).T
    ang = uniform_workspace_angles(cfg.workspace, 500, np.random.default_rng(7), margin)
    assert ang.shape == (500, 3)
    assert np.array_equal(ang, np.random.default_rng(7).uniform(lo, hi, size=(500, 3)))
    assert np.all(ang >= lo) and np.all(ang <= hi) and np.all(ang[:, 1] >= 0)
    rng = np.random.default_rng(7)
    first = uniform_workspace_angles(cfg.workspace, 5, rng, margin)
    assert not np.array_equal(first, uniform_workspace_angles(cfg.workspace, 5, rng, margin))


def test_inverse_refuses_exactly_the_poses_reachable_rejects(cfg, kin):
    from psu_opt.mechanisms.psu_s.kinematics import MIN_LEG_WZ
    rng = np.random.default_rng(14)
    ang = rng.uniform([0, 0, -np.pi], [2 * np.pi, 1.2, np.pi], size=(400, 3))
    R = kin.rotations(ang)
    ok = kin.reachable(R)
    assert 0 < ok.sum() < len(R)
    kin.inverse(R[ok])
    for k in np.flatnonzero(~ok)[:5]:
        with pytest.raises(UnreachablePose, match="is unreachable"):
            kin.inverse(R[k:k + 1])
    # A stricter leg test rejects more, never fewer.
    assert not np.any(kin.reachable(R, min_leg_wz=10 * MIN_LEG_WZ) & ~ok)
