"""Exact erroneous chain versus the screw-theory linear model, and physical checks."""

import numpy as np
import pytest

from psu_opt.error_model import inactive_errors, linear_model, pose_error_twist
from psu_opt.errors.chain import error_chain
from psu_opt.exceptions import InputError
from tests.conftest import random_angles

E_Z = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def chain(cfg):
    return error_chain(cfg)


@pytest.fixture(scope="module")
def lin(chain):
    return linear_model(chain)


@pytest.fixture(scope="module")
def poses(cfg, kin):
    rng = np.random.default_rng(21)
    R = kin.rotations(random_angles(cfg, 60, rng))
    return R, kin.inverse(R)


def test_nominal_closure(chain, kin, poses):
    R, d = poses
    Rs, p, z = chain.pose(d, np.zeros(chain.n))
    assert np.abs(Rs - R).max() < 1e-9
    origin = kin.geometry.h_mm * E_Z + kin.geometry.h0_mm * R[:, :, 2]
    assert np.abs(p - origin).max() < 1e-9
    assert np.abs(z - chain.nominal_joints(R)).max() < 1e-9


def test_screw_jc_equals_ad_of_exact_chain(chain, lin, poses):
    R, d = poses
    Jc = lin.jc(R)
    Jad = lin.exact_jacobian(d, R)
    scale = np.abs(Jad).max(axis=(0, 1))  # per entry, over poses and rows
    active = scale > 1e-9 * scale.max()
    err = np.abs(Jc - Jad).max(axis=(0, 1))
    assert np.all(err[active] <= 1e-8 * scale[active])
    assert np.all(err[~active] <= 1e-8 * scale.max())


def test_first_order_agreement_is_second_order(cfg, chain, lin, poses):
    R, d = poses
    cat = chain.catalog
    names = cat.subset("paper-18-types")
    rng = np.random.default_rng(22)
    tol = cat.tolerances_internal(names)
    eps = np.zeros((len(d), chain.n))
    idx = [cat.index[n] for n in names]
    eps[:, idx] = rng.normal(0, 1, (len(d), len(names))) * tol
    Jc = lin.jc(R)
    p0 = cfg.geometry.h_mm * E_Z + cfg.geometry.h0_mm * R[:, :, 2]
    z0 = chain.nominal_joints(R)
    resid = []
    for s in (1.0, 0.1):
        Rs, p, _ = chain.pose(d, s * eps, z0=z0)
        exact = pose_error_twist(R, p0, Rs, p)
        lin_pred = np.einsum("nij,nj->ni", Jc, s * eps)
        resid.append(np.linalg.norm(exact - lin_pred, axis=1))
    ratio = resid[0] / resid[1]
    assert np.all((ratio > 70) & (ratio < 140)), ratio


def test_large_errors_converge(cfg, chain, kin):
    """Errors of 20x the Table 4 tolerances.

    One type at a time (all three limbs at once for the PSU types), every pose closes. All 18 types
    together at 20x with random signs shift the torsion singularity (phi = 0 at zero tilt) by more
    than the 15 deg that separate it from the workspace edge phi = -15 deg, so a few poses at that
    edge have no assembly left on this branch: those must be reported, and only those.
    """
    rng = np.random.default_rng(23)
    R = kin.rotations(random_angles(cfg, 200, rng))
    d = kin.inverse(R)
    cat = chain.catalog
    names = cat.subset("paper-18-types")
    tol = dict(zip(names, cat.tolerances_internal(names)))
    for key in {cat.entry(n).type_key for n in names}:
        members = [n for n in names if cat.entry(n).type_key == key]
        eps = np.zeros((len(d), chain.n))
        eps[:, [cat.index[n] for n in members]] = 20 * np.array([tol[n] for n in members]) * rng.choice([-1, 1], (len(d), len(members)))
        Rs, _, _ = chain.pose(d, eps)  # raises if any pose fails to close
        assert np.isfinite(Rs).all()
    eps = np.zeros((len(d), chain.n))
    eps[:, [cat.index[n] for n in names]] = 20 * np.array([tol[n] for n in names]) * rng.choice([-1, 1], (len(d), len(names)))
    Rs, _, _ = chain.pose(d, eps, check=False)
    failed = np.isnan(Rs[:, 0, 0])
    assert failed.mean() <= 0.02
    phi_deg = np.degrees(kin.angles_of(R))[:, 2]
    assert np.all(phi_deg[failed] > -20.0)
    with pytest.raises(InputError, match="the exact chain did not close") if failed.any() else _nothing():
        chain.pose(d, eps)


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_failed_closure_is_reported(chain, kin):
    R = kin.rotations(np.radians([[30, 15, -40]]))
    d = kin.inverse(R)
    eps = chain.catalog.vector({"dl_1": -150.0})
    with pytest.raises(InputError, match=r"pose 0 \(d = .*\): the exact chain did not close"):
        chain.pose(d, eps)


def _exact(chain, d, name, value, R):
    eps = chain.catalog.vector({name: value})
    return chain.pose(d, eps, z0=chain.nominal_joints(R))


def test_home_offset_is_slider_offset(chain, kin, poses):
    R, d = poses[0][:10], poses[1][:10]
    Rs, _, _ = _exact(chain, d, "dd_2", 0.3, R)
    shifted = d + np.array([0.0, 0.3, 0.0])
    # Hand-built prototype: the nominal points-and-lengths mechanism with slider 2 moved 0.3 mm.
    assert np.abs(kin.inverse(Rs) - shifted).max() < 1e-9


def _points(cfg, R, p, d):
    b = cfg.geometry.b_mm * np.array([[np.cos(t), np.sin(t), 0] for t in np.arange(3) * 2 * np.pi / 3])
    a0 = cfg.geometry.a_mm * np.array([[np.cos(t), np.sin(t), 0] for t in np.arange(3) * 2 * np.pi / 3])
    A = p[:, None, :] + np.einsum("nij,kj->nki", R, a0)
    C = b[None] + d[:, :, None] * E_Z
    return A, C


def test_leg_length_error_is_leg_length(cfg, chain, poses):
    R, d = poses[0][:10], poses[1][:10]
    Rs, p, _ = _exact(chain, d, "dl_3", 0.8, R)
    A, C = _points(cfg, Rs, p, d)
    legs = np.linalg.norm(A - C, axis=2)
    assert np.abs(legs - (cfg.geometry.l_mm + np.array([0, 0, 0.8]))).max() < 1e-9
    assert np.abs(p - cfg.geometry.h_mm * E_Z - cfg.geometry.h0_mm * Rs[:, :, 2]).max() < 1e-9


@pytest.mark.parametrize("name,dh,dh0", [("dh", 1.0, 0.0), ("dh0", 0.0, 0.8)])
def test_spherical_joint_height_errors(cfg, chain, poses, name, dh, dh0):
    R, d = poses[0][:10], poses[1][:10]
    Rs, p, _ = _exact(chain, d, name, dh + dh0, R)
    g = cfg.geometry
    C4 = (g.h_mm + dh) * E_Z
    assert np.abs(p - C4 - (g.h0_mm + dh0) * Rs[:, :, 2]).max() < 1e-9
    A, C = _points(cfg, Rs, p, d)
    assert np.abs(np.linalg.norm(A - C, axis=2) - g.l_mm).max() < 1e-9
    # And the platform did move: these errors are not silently inert.
    assert np.abs(Rs - R).max() > 1e-5


def test_errors_with_no_effect_are_listed(chain, lin, poses):
    R, _ = poses
    zero = inactive_errors(lin.jc(R), chain.catalog.names)
    geometric_zero = {n for n in zero if not n.startswith(("lc_", "frame_", "reg_"))}
    expected = {f"{k}_{i}" for i in (1, 2, 3) for k in ("da12", "db12", "da23", "da34", "dz45", "da45",
                                                           "dz56", "da56", "db76", "dg76")}
    expected |= {"da12_s", "da23_s", "db34_s"}
    assert geometric_zero == expected
    # The paper's 18 types all act on the pose.
    assert not set(chain.catalog.subset("paper-18-types")) & set(zero)
