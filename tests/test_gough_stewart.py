"""The Gough-Stewart hexapod's package (issue 26): kinematics, exact chain, linear model,
identifiability, config sections and export, each against an independent computation.

The example config is configs/hexapod.yaml, the lab hexapod that ``psu-opt example --mechanism
gough_stewart`` ships."""

from __future__ import annotations

import inspect
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

import psu_opt.mechanisms
from psu_opt.catalog import Catalog
from psu_opt.exceptions import ChainNotClosed, InputError, UnreachablePose
from psu_opt.mechanisms.gough_stewart import GOUGH_STEWART, GoughStewart
from psu_opt.mechanisms.gough_stewart import export as gs_export
from psu_opt.mechanisms.gough_stewart.catalog import SPEC
from psu_opt.mechanisms.gough_stewart.chain import chain_for
from psu_opt.mechanisms.gough_stewart.kinematics import kinematics_for
from psu_opt.mechanisms.gough_stewart.screw_model import linear_model
from psu_opt.mechanisms.gough_stewart.setup import Geometry, read_geometry, read_workspace
from psu_opt.mechanisms.gough_stewart import limits
from psu_opt.mechanisms.interface import Mechanism, PoseFrames
from psu_opt.reader import Reader

ROOT = Path(__file__).resolve().parents[1]
HEXAPOD_CONFIG = ROOT / "configs" / "hexapod.yaml"
TARGETS = ("T1", "T2", "T3")


# ---- independent NumPy: R = Rz(rz) Ry(ry) Rx(rx) and the leg equations ------------------------

def rot_zyx(r):
    """(N, 3) (rx, ry, rz) -> (N, 3, 3), written out element by element."""
    a, b, c = np.atleast_2d(r).T
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    return np.stack([np.stack([cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa], -1),
                     np.stack([sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa], -1),
                     np.stack([-sb, cb * sa, cb * ca], -1)], -2)


def leg_lengths(B, P, poses):
    x = np.atleast_2d(poses)
    R = rot_zyx(x[:, 3:])
    return np.linalg.norm(x[:, None, :3] + np.einsum("nij,lj->nli", R, P) - B, axis=2)


def tolerances(cat):
    return np.array([cat.identification_scale(n) * cat.entry(n).to_internal for n in cat.names])


@pytest.fixture(scope="module")
def raw():
    return yaml.safe_load(HEXAPOD_CONFIG.read_text())


@pytest.fixture(scope="module")
def setup_records(raw):
    r = Reader("hexapod.yaml")
    return read_geometry(r, raw["geometry"]), read_workspace(r, raw["workspace"])


@pytest.fixture(scope="module")
def kin(setup_records):
    return kinematics_for(*setup_records)


@pytest.fixture(scope="module")
def chain(setup_records):
    g, w = setup_records
    return chain_for(g, TARGETS, w)


@pytest.fixture
def hexcfg():
    from psu_opt.config import load_config
    return load_config(HEXAPOD_CONFIG)


def poses(setup_records, n, seed, margin_deg=0.0):
    return GOUGH_STEWART.sample_poses(setup_records[1], n, np.random.default_rng(seed), margin_deg)


# ---- kinematics -----------------------------------------------------------------------------

def test_every_abstract_method_is_the_hexapods_own():
    assert isinstance(GOUGH_STEWART, Mechanism)
    for name, member in inspect.getmembers(Mechanism, predicate=inspect.isfunction):
        if getattr(member, "__isabstractmethod__", False):
            assert getattr(GoughStewart, name) is not member, name


def test_forward_after_inverse_returns_the_pose(setup_records, kin):
    x = poses(setup_records, 300, 1, margin_deg=1.0)
    back = kin.forward(kin.inverse(x))
    assert np.abs(back[:, :3] - x[:, :3]).max() < 1e-9  # mm
    assert np.degrees(np.abs(back[:, 3:] - x[:, 3:])).max() < 1e-9  # deg
    # Seeded from the commanded pose, too.
    seeded = kin.forward(kin.inverse(x), seed=x + 0.01)
    assert np.abs(seeded - x).max() < 1e-11


def test_inverse_matches_the_numpy_closed_form(setup_records, kin):
    g, _ = setup_records
    x = poses(setup_records, 200, 2)
    d = kin.inverse(x)
    np.testing.assert_allclose(d, leg_lengths(g.base_array(), g.platform_array(), x), rtol=1e-14, atol=1e-12)
    R, p = kin.frames(x)
    np.testing.assert_allclose(R, rot_zyx(x[:, 3:]), atol=1e-15)
    np.testing.assert_allclose(kin.poses_of(R, p), x, atol=1e-14)
    np.testing.assert_allclose(kin.inverse(R, p_mm=p), d, atol=1e-12)
    np.testing.assert_array_equal(kin.inverse_poses(x), d)
    assert kin.pose_text(x[0]).startswith(f"px, py, pz = {x[0, 0]:.4g}, ") and kin.pose_text(x[0]).endswith(" deg")


def test_an_unreachable_pose_or_reading_is_named(setup_records, kin):
    x = poses(setup_records, 3, 3)
    x[1] = 0.0  # the platform in the base plane: the legs are horizontal and cannot hold it up
    with pytest.raises(UnreachablePose, match=r"^P2 \(px, py, pz = .*\) is unreachable: the legs are near-singular"):
        kin.inverse(x, labels=["P1", "P2", "P3"])
    d = kin.inverse(x[[0, 2]])
    d[1] = 100.0  # shorter than the joints' radial distance: no pose has these lengths
    with pytest.raises(ChainNotClosed, match=r"^pose 1 \(d = 100\.0000, .*forward position did not converge"):
        kin.forward(d)


def test_the_condition_number_is_dimensionless_and_moderate(setup_records, kin):
    x = poses(setup_records, 100, 4)
    c = kin.condition_number(x)
    assert np.all((c > 1) & (c < 10))
    J = kin.jacobian(x)
    # Rows [n_i, (R P_i) x n_i]: the unit legs, against the NumPy closed form.
    g, _ = setup_records
    q = x[:, None, :3] + np.einsum("nij,lj->nli", rot_zyx(x[:, 3:]), g.platform_array()) - g.base_array()
    np.testing.assert_allclose(J[:, :, :3], q / np.linalg.norm(q, axis=2, keepdims=True), atol=1e-14)


# ---- the exact chain ----------------------------------------------------------------------------

def test_the_chain_at_zero_error_is_the_nominal_kinematics(setup_records, kin, chain):
    x = poses(setup_records, 50, 5)
    d = kin.inverse(x)
    R, p, z = chain.pose(d, np.zeros(chain.n))
    np.testing.assert_allclose(z, x, atol=1e-11)
    np.testing.assert_allclose(R, kin.rotations(x), atol=1e-12)
    np.testing.assert_allclose(p, x[:, :3], atol=1e-10)
    np.testing.assert_allclose(chain.exact_inverse_frames(R, p, np.zeros(chain.n)), d, atol=1e-10)
    assert chain.n_joints == 6 and chain.n_actuators == 6 and chain.n == len(chain.catalog)
    np.testing.assert_array_equal(chain.nominal_joints(x), x)
    np.testing.assert_allclose(chain.nominal_joints(R, p), x, atol=1e-12)
    with pytest.raises(ValueError, match="needs the platform position"):
        chain.nominal_joints(R)


def test_the_chain_with_errors_against_the_leg_equations(setup_records, kin, chain):
    g, _ = setup_records
    cat = chain.catalog
    rng = np.random.default_rng(6)
    x = poses(setup_records, 40, 7)
    d = kin.inverse(x)
    eps = rng.normal(size=chain.n) * tolerances(cat) * 3
    R, p, _ = chain.pose(d, eps)
    leg = [[cat.index[f"d{k}{i}_{ax}"] for ax in "xyz"] for k in "BP" for i in range(1, 7)]
    dB, dP = eps[np.array(leg[:6])], eps[np.array(leg[6:])]
    dl = eps[[cat.index[f"dl{i}"] for i in range(1, 7)]]
    dk = eps[[cat.index[f"dk{i}"] for i in range(1, 7)]]
    true = np.linalg.norm(p[:, None] + np.einsum("nij,lj->nli", R, g.platform_array() + dP) - (g.base_array() + dB),
                          axis=2)
    np.testing.assert_allclose(true, (1 + 1e-6 * dk) * d + dl, atol=1e-9)
    assert np.abs(p - x[:, :3]).max() > 0.1  # the errors did move the platform
    # The exact inverse at the reached frames gives the readings back; in the interface's form too.
    np.testing.assert_allclose(chain.exact_inverse_frames(R, p, eps), d, atol=1e-9)
    z = chain.nominal_joints(R, p)
    d2, res = chain.exact_inverse(R, d, z, eps)
    np.testing.assert_allclose(d2, d, atol=1e-9)
    assert res.max() < 1e-9
    # The target offsets and the registration do not move the platform.
    other = np.zeros(chain.n)
    other[[cat.index[n] for n in cat.names if n.startswith(("lc_", "reg_"))]] = 1.0
    np.testing.assert_allclose(chain.pose(d, other)[2], x, atol=1e-11)


# ---- the linear model -------------------------------------------------------------------------

def test_the_linear_model_against_ad_and_finite_differences(setup_records, kin, chain):
    lin = linear_model(chain)
    x = poses(setup_records, 4, 8)
    d = kin.inverse(x)
    Jc = lin.jc(x)
    assert Jc.shape == (4, 6, chain.n)
    np.testing.assert_allclose(lin.exact_jacobian(d, x), Jc, atol=1e-12 * np.abs(Jc).max() + 1e-13)
    R0, p0, _ = chain.pose(d, np.zeros(chain.n))
    cat = chain.catalog
    for name in ("dB3_x", "dP2_y", "dP5_z", "dl6", "dk1"):
        h = 1e-3 * cat.identification_scale(name)
        e = np.zeros(chain.n)
        e[cat.index[name]] = h
        Rp, pp, _ = chain.pose(d, e)
        Rm, pm, _ = chain.pose(d, -e)
        v = (pp - pm) / (2 * h)
        W = (Rp - Rm) @ np.swapaxes(R0, 1, 2) / (2 * h)
        w = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
        k = cat.index[name]
        np.testing.assert_allclose(np.concatenate([v, w], axis=1), Jc[:, :, k], atol=1e-7 * np.abs(Jc[:, :, k]).max())


# ---- identifiability --------------------------------------------------------------------------

def reading_jacobian(chain, x, targets, names, sigma=0.015):
    """Whitened Jacobian (3 T P, len(names)) of target readings: a target moves by
    v + w x (R t) + R dt, plus the registration's (x, y, z) and w_reg x (p + R t)."""
    cat = chain.catalog
    Jc = linear_model(chain).jc(x)
    R, p = rot_zyx(x[:, 3:]), x[:, :3]
    blocks = []
    for j, t in enumerate(targets):
        arm = R @ t
        dy = Jc[:, :3, :] - np.cross(arm[:, :, None], Jc[:, 3:, :], axis=1)
        for a in range(3):
            dy[:, :, cat.index[f"lc_{TARGETS[j]}_{'xyz'[a]}"]] += R[:, :, a]
            dy[:, a, cat.index[f"reg_{'xyz'[a]}"]] += 1.0
            e = np.zeros(3)
            e[a] = 1.0
            dy[:, :, cat.index[f"reg_{'abg'[a]}"]] += np.cross(e, p + arm) * np.pi / 180
        blocks.append(dy)
    H = np.concatenate(blocks, axis=1)[:, :, [cat.index[n] for n in names]].reshape(-1, len(names))
    return H * np.array([cat.identification_scale(n) for n in names]) / sigma


def geometric_and_offsets(cat):
    return [n for n in cat.names if n[:2] in ("dB", "dP", "dl")] + [n for n in cat.names if n.startswith("lc_")]


def test_45_of_the_51_parameters_are_identifiable_and_the_null_space_is_the_platform_frames(setup_records, chain, raw):
    x = poses(setup_records, 60, 9)
    targets = np.array([raw["tracker"]["targets_mm"][t] for t in TARGETS], dtype=float)
    cat = chain.catalog
    names = geometric_and_offsets(cat)
    assert len(names) == 51
    H = reading_jacobian(chain, x, targets, names)
    s = np.linalg.svd(H, compute_uv=False)
    assert int(np.sum(s > 1e-8 * s[0])) == 45
    assert s[44] > 1e-5 * s[0] and s[45] < 1e-12 * s[0]  # a clear gap
    # The six null directions: dP_i = a + w x P_i with dt_j = a + w x t_j.
    P = setup_records[0].platform_array()
    scale = np.array([cat.identification_scale(n) for n in names])
    null = []
    for k in range(6):
        a, w = np.eye(6)[k, :3], np.eye(6)[k, 3:]
        v = np.zeros(len(names))
        for i in range(6):
            for c in range(3):
                v[names.index(f"dP{i + 1}_{'xyz'[c]}")] = (a + np.cross(w, P[i]))[c]
        for j, t in enumerate(targets):
            for c in range(3):
                v[names.index(f"lc_{TARGETS[j]}_{'xyz'[c]}")] = (a + np.cross(w, t))[c]
        null.append(v / scale)
    N = np.array(null).T
    assert np.linalg.matrix_rank(N) == 6
    assert np.abs(H @ N).max() < 1e-9 * np.abs(H).max() * np.abs(N).max()


def turned(geometry, deg):
    """The same machine turned about the base's z (base and platform joints alike)."""
    Rz = rot_zyx([[0.0, 0.0, np.radians(deg)]])[0]
    return Geometry(tuple(map(tuple, geometry.base_array() @ Rz.T)), tuple(map(tuple, geometry.platform_array() @ Rz.T)))


@pytest.mark.parametrize("turn_deg, full_gauge", [
    (0.0, ("dB2_x", "dB2_z", "dB3_z")),   # the example: B_1B_2 along y
    (90.0, ("dB2_y", "dB2_z", "dB3_z")),  # B_1B_2 along x: dB2_x would not move with any turn
    (30.0, ("dB2_x", "dB2_z", "dB3_z")),   # B_1B_2 across x and y: still x and z (the least along it)
])
@pytest.mark.parametrize("estimate, registration", [("translation", "xyz"), ("full", "xyzabg")])
def test_the_gauge_removes_exactly_what_the_registration_takes_up(setup_records, raw, estimate, registration, turn_deg,
                                                                  full_gauge):
    g = turned(setup_records[0], turn_deg)
    chain = chain_for(g, TARGETS, setup_records[1])
    x = poses(setup_records, 60, 10)
    targets = np.array([raw["tracker"]["targets_mm"][t] for t in TARGETS], dtype=float)
    cat = chain.catalog
    base = geometric_and_offsets(cat)
    reg = [f"reg_{a}" for a in registration]

    def null_dim(names):
        s = np.linalg.svd(reading_jacobian(chain, x, targets, names), compute_uv=False)
        return len(names) - int(np.sum(s > 1e-9 * s[0]))

    assert null_dim(base + reg) == 6 + len(reg)  # the base's rigid motion joins the platform frame's six
    gauge = GOUGH_STEWART.gauge(SimpleNamespace(geometry=g))[estimate]
    assert gauge == ("dB1_x", "dB1_y", "dB1_z") + (full_gauge if estimate == "full" else ())
    assert null_dim([n for n in base if n not in gauge] + reg) == 6
    # A rigid motion of all base joints is a null direction with the registration's opposite.
    names = base + reg
    v = np.zeros(len(names))
    c = np.array([0.3, -0.2, 0.5])
    for i in range(6):
        for k in range(3):
            v[names.index(f"dB{i + 1}_{'xyz'[k]}")] = c[k]
    for k in range(3):
        v[names.index(f"reg_{'xyz'[k]}")] = -c[k]
    H = reading_jacobian(chain, x, targets, names)
    scale = np.array([cat.identification_scale(n) for n in names])
    assert np.abs(H @ (v / scale)).max() < 1e-9 * np.abs(H).max()


def test_the_gauge_of_the_config_and_the_default_set(hexcfg):
    assert GOUGH_STEWART.gauge(hexcfg)["full"] == ("dB1_x", "dB1_y", "dB1_z", "dB2_x", "dB2_z", "dB3_z")
    assert GOUGH_STEWART.default_parameters in SPEC.subsets and hexcfg.identification.parameters == "standard"


# ---- catalog ----------------------------------------------------------------------------------

def test_the_catalog_names_tolerances_and_subsets():
    cat = Catalog(SPEC, TARGETS)
    geometric = [e.name for e in SPEC.entries]
    assert len(geometric) == 48 and geometric[:8] == ["dB1_x", "dB1_y", "dB1_z", "dP1_x", "dP1_y", "dP1_z", "dl1", "dk1"]
    assert {cat.entry(n).tolerance for n in geometric if n.startswith(("dB", "dP"))} == {0.1}
    assert cat.entry("dl3").tolerance == 0.5 and cat.entry("dk3").tolerance == 100.0 and cat.entry("dk3").unit == "ppm"
    standard = cat.subset("standard")
    assert len(standard) == 42 + 9 and not any(n.startswith("dk") for n in standard)
    assert set(cat.subset("full")) == set(standard) | {f"dk{i}" for i in range(1, 7)}
    assert "frame_a" not in cat.names and cat.names[-6:] == [f"reg_{a}" for a in "xyzabg"]


# ---- config --------------------------------------------------------------------------------------

def test_the_config_reads_and_round_trips(hexcfg, raw):
    from psu_opt.config import config_from_dict, config_to_dict
    from psu_opt.mechanisms import build_catalog
    assert hexcfg.mechanism == "gough_stewart" and not hexcfg.limits.any()
    assert config_from_dict(config_to_dict(hexcfg), source="again.yaml") == hexcfg
    full = {**raw, "geometry": {**raw["geometry"], "base_axes": [[0, 0, 1]] * 6, "platform_axes": [[0, 0.1, -1]] * 6},
            "limits": {"stroke_mm": [450.0, 650.0], "joint_cone_deg": {"base": 40.0, "platform": 45.0},
                       "line_of_sight": {"acceptance_deg": 60.0,
                                         "normals": {"T1": [0, 0, 1], "T2": [0, 0, 1], "T3": [0, 0, 1]}},
                       "min_spacing_deg": 0.5},
            "tolerances": {"dl2": 0.3, "dk1": 50.0}}
    c = config_from_dict(full, source="full.yaml")
    assert c.limits.stroke_mm == ((450.0, 650.0),) * 6 and c.limits.platform_cone_deg == 45.0
    again = config_to_dict(c)
    assert config_from_dict(again, source="again.yaml") == c
    assert build_catalog(c).entry("dk1").tolerance == 50.0


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["geometry"]["base_joints_mm"].pop(), r"geometry\.base_joints_mm: expected 6 points \[x, y, z\], one per leg; got 5"),
    (lambda d: d["geometry"]["platform_joints_mm"].append([0, 0, 0]), r"geometry\.platform_joints_mm: expected 6 points .* got 7"),
    (lambda d: d["geometry"].__setitem__("platform_joints_mm", [[10.0 * i, 0, 0] for i in range(6)]),
     r"geometry\.platform_joints_mm: the six joints are collinear"),
    (lambda d: d["geometry"]["base_joints_mm"].__setitem__(1, d["geometry"]["base_joints_mm"][0]),
     r"geometry\.base_joints_mm: joints 1 and 2 are 0 mm apart"),
    (lambda d: d["geometry"]["base_joints_mm"].__setitem__(2, [1.0, "a", 0.0]),
     r"geometry\.base_joints_mm\[2\]\[1\]: expected a number"),
    (lambda d: d["geometry"].__setitem__("base_axes", [[0, 0, 0]] * 6), r"geometry\.base_axes\[0\]: expected a non-zero"),
    (lambda d: d["geometry"].__setitem__("a_mm", 3.0), r"geometry\.a_mm: unknown key"),
    (lambda d: d["workspace"].__setitem__("px_mm", [40.0, -40.0]), r"workspace\.px_mm: expected \[low, high\] with low < high"),
    (lambda d: d["workspace"].pop("rz_deg"), r"workspace\.rz_deg: required key is missing"),
    (lambda d: d["workspace"].__setitem__("ry_deg", [-88.0, 8.0]), r"workspace\.ry_deg: .* within 5 deg of \+/-90"),
    (lambda d: d["workspace"].__setitem__("pz_mm", [-10.0, 10.0]), r"workspace: the nominal inverse is unreachable at the centre of the box .*near-singular"),
    (lambda d: d.__setitem__("limits", {"stroke_mm": [[400.0, 600.0]] * 5}), r"limits\.stroke_mm: expected one \[low, high\] for every leg or 6"),
    (lambda d: d.__setitem__("limits", {"stroke_mm": [600.0, 700.0]}), r"limits\.stroke_mm: leg 1 needs 533\.\d+ mm at the workspace's centre"),
    (lambda d: d.__setitem__("limits", {"joint_cone_deg": {"base": -3}}), r"limits\.joint_cone_deg\.base: expected a positive"),
    (lambda d: d.__setitem__("limits", {"u_joint_deg": {}}), r"limits\.u_joint_deg: unknown key"),
    (lambda d: d.__setitem__("workspace_deg", {}), r"workspace_deg: unknown key"),
    (lambda d: d.__setitem__("tolerances", {"dl_1": 0.2}), r"tolerances\.dl_1: unknown error name"),
])
def test_a_bad_section_is_one_line_naming_the_key(raw, edit, message):
    import copy

    from psu_opt.config import config_from_dict
    data = copy.deepcopy(raw)
    edit(data)
    with pytest.raises(InputError) as exc:
        config_from_dict(data, source="lab.yaml")
    text = str(exc.value)
    assert "\n" not in text and text.startswith("lab.yaml: ")
    assert __import__("re").search(message, text), text


# ---- poses, limits, export ------------------------------------------------------------------------

def test_poses_columns_sampling_and_errors(setup_records):
    w = setup_records[1]
    a = GOUGH_STEWART.sample_poses(w, 500, np.random.default_rng(11))
    np.testing.assert_array_equal(a, GOUGH_STEWART.sample_poses(w, 500, np.random.default_rng(11)))
    assert not w.outside(a).any() and w.outside(a + np.array([0, 0, 81.0, 0, 0, 0])).all()
    np.testing.assert_allclose(GOUGH_STEWART.poses_from_output(GOUGH_STEWART.poses_to_output(a)), a, atol=1e-15)
    R, p = GOUGH_STEWART.frames_of(kinematics_for(*setup_records), a)
    np.testing.assert_allclose(GOUGH_STEWART.poses_of(R, p), a, atol=1e-14)
    np.testing.assert_allclose(GOUGH_STEWART.platform_origin(setup_records[0], a), a[:, :3])
    moved = a + np.array([0.1, 0, 0, 0, 0, np.radians(0.2)])
    err = GOUGH_STEWART.coordinate_errors(R, p, *GOUGH_STEWART.frames_of(kinematics_for(*setup_records), moved))
    np.testing.assert_allclose(err, np.tile([0.1, 0, 0, 0, 0, 0.2], (len(a), 1)), atol=1e-9)
    assert "pz [460.0, 540.0] mm" in w.describe() and "rz [-12.0, 12.0] deg" in w.describe()


def test_pose_symbols_rules_and_view(setup_records):
    from psu_opt.plots import PoseView
    m = GOUGH_STEWART
    assert len(m.pose_symbols) == len(m.error_symbols) == len(m.error_names) == len(m.pose_columns) == 6
    assert m.coordinate_rules == {}  # ry stays 5 deg or more from +/-90 (the workspace reader), so rx, rz mean something
    assert m.coordinate_defined(poses(setup_records, 5, 15)).all()
    view = PoseView(**m.pose_view(setup_records[1]))
    assert view.panels() == ((0, 1, 2), (3, 4, 5)) and view.label(2) == "pz (mm)" and view.label(5) == "rz (deg)"


def test_limits_stroke_cones_and_line_of_sight(raw, setup_records, kin):
    from psu_opt.config import config_from_dict
    c = config_from_dict({**raw, "limits": {"stroke_mm": [480.0, 600.0], "joint_cone_deg": {"base": 30.0},
                                            "line_of_sight": {"acceptance_deg": 60.0, "normals": {
                                                "T1": [-1, 0.3, 0], "T2": [-1, 0.3, 0.1], "T3": [1, 0, 0]}}}})
    x = poses(setup_records, 200, 12)
    d = kin.inverse(x)
    R, p = kin.frames(x)
    ok = GOUGH_STEWART.within_limits(c, PoseFrames(x, R, p), d)
    np.testing.assert_array_equal(limits.within_limits(c, R, d), ok)  # positions from the forward solve
    g = setup_records[0]
    q = x[:, None, :3] + np.einsum("nij,lj->nli", R, g.platform_array()) - g.base_array()
    tilt = np.degrees(np.arccos(q[:, :, 2] / np.linalg.norm(q, axis=2)))
    np.testing.assert_array_equal(ok, np.all((d >= 480) & (d <= 600), axis=1) & np.all(tilt <= 30.0, axis=1))
    assert 0 < ok.sum() < len(ok)
    seen = GOUGH_STEWART.visible_targets(c, PoseFrames(x, R, p))
    assert seen.shape == (200, 3) and seen[:, 2].sum() == 0 and seen[:, :2].all()


def test_the_export_is_exact_and_refuses_the_grid_form(hexcfg):
    from psu_opt.manipulator import ManipulatorModel
    cat = Catalog(SPEC, TARGETS)
    rng = np.random.default_rng(13)
    names = [n for n in cat.names if not n.startswith("reg_")]
    values = rng.normal(size=len(names)) * np.array([cat.identification_scale(n) for n in names])
    model = ManipulatorModel(hexcfg, errors=tuple(zip(names, values.tolist())))
    doc, n_check = GOUGH_STEWART.export(model, False, None)
    assert doc["schema"] == "psu_opt.export.gough_stewart/1" and n_check == gs_export.CHECK_POSES
    assert doc["max_deviation_mm"] < 1e-9 and doc["max_deviation_deg"] < 1e-9
    # The export's IK, applied to its numbers, is the exact chain's inverse at the platform frame.
    x = poses((hexcfg.geometry, hexcfg.workspace), 20, 14)
    R_T, p_T = GOUGH_STEWART.frames_of(model.kinematics, x)
    F, o = np.array(doc["frame_rotation"]), np.array(doc["frame_offset_mm"])
    d = model.chain.exact_inverse_frames(R_T @ F, p_T + R_T @ o, model.eps)
    np.testing.assert_allclose(gs_export.reference_commands(doc, x), d, atol=1e-9)
    nominal, _ = GOUGH_STEWART.export(ManipulatorModel.nominal(hexcfg), False, None)
    np.testing.assert_allclose(gs_export.reference_commands(nominal, x), leg_lengths(
        hexcfg.geometry.base_array(), hexcfg.geometry.platform_array(), x), atol=1e-10)
    assert nominal["frame_offset_mm"] == [0.0, 0.0, 0.0] or np.abs(nominal["frame_offset_mm"]).max() < 1e-12
    with pytest.raises(InputError, match="grid: the hexapod has no grid form"):
        GOUGH_STEWART.export(model, True, None)


# ---- the calibration path on poses (the generic layers with the hexapod registered) ------------

def with_options(config, estimate="fixed", prior="none"):
    import dataclasses
    return dataclasses.replace(config, tracker=dataclasses.replace(config.tracker, registration_estimate=estimate),
                               identification=dataclasses.replace(config.identification, prior=prior))


def true_errors(cat, names, rng):
    eps = np.zeros(len(cat))
    eps[[cat.index[n] for n in names]] = rng.uniform(-1, 1, len(names)) * np.array(
        [cat.identification_scale(n) * cat.entry(n).to_internal for n in names])
    return eps


def test_the_problem_poses_and_linear_jacobian_are_the_hexapods(hexcfg, raw):
    from psu_opt.identification import CalibrationProblem
    from psu_opt.measurement import simulate
    cfg = with_options(hexcfg, "full")
    x = poses((cfg.geometry, cfg.workspace), 12, 21)
    meas = simulate(cfg, kinematics_for(cfg.geometry, cfg.workspace).inverse(x), np.zeros(63),
                    np.random.default_rng(0), noise_std_mm=0.0)
    pr = CalibrationProblem(cfg, meas)
    # The nominal forward solutions are the poses themselves, with their frames.
    np.testing.assert_allclose(pr.nominal.poses, x, atol=1e-9)
    np.testing.assert_allclose(pr.nominal.R, rot_zyx(x[:, 3:]), atol=1e-12)
    np.testing.assert_allclose(pr.nominal.p, x[:, :3], atol=1e-9)
    np.testing.assert_array_equal(pr.z_nominal, pr.nominal.poses)
    assert pr.names[-6:] == [f"reg_{a}" for a in "xyzabg"]
    targets = np.array([raw["tracker"]["targets_mm"][t] for t in TARGETS], dtype=float)
    H = pr.linear_jacobian() * pr.tol
    H_ref = reading_jacobian(pr.chain, x, targets, pr.names)
    np.testing.assert_allclose(H, H_ref, atol=1e-9 * np.abs(H_ref).max())
    # Poses the caller knows (a design's) stand in for the forward solve.
    known = CalibrationProblem(cfg, meas, nominal=x)
    np.testing.assert_array_equal(known.nominal.poses, x)
    np.testing.assert_allclose(known.linear_jacobian() * known.tol, H_ref, atol=1e-9 * np.abs(H_ref).max())
    # The exact Jacobian at eps = 0 is the linear one.
    J = pr.jacobian(np.zeros(len(pr.names)), pr.evaluate(np.zeros(len(pr.names)))) * pr.tol
    np.testing.assert_allclose(J, H_ref, atol=1e-7 * np.abs(H_ref).max())


def test_identify_recovers_the_identifiable_combinations_of_a_simulated_hexapod(hexcfg):
    """Noise-free target readings of a hexapod with tolerance-sized errors of the ``standard`` set:
    the fit reproduces the readings, at its poses and at others, to about 1e-6 of what the errors
    move them, and its base estimates are the truth's identifiable combinations."""
    from psu_opt.identification import identify
    from psu_opt.measurement import measurement_model, simulate
    cfg = with_options(hexcfg, "fixed")
    kin = kinematics_for(cfg.geometry, cfg.workspace)
    cat = Catalog(SPEC, TARGETS)
    names = cat.subset("standard")
    eps = true_errors(cat, names, np.random.default_rng(3))
    x = poses((cfg.geometry, cfg.workspace), 40, 4)
    meas = simulate(cfg, kin.inverse(x), eps, np.random.default_rng(5), noise_std_mm=0.0)
    res = identify(cfg, meas)
    idf = res.identifiability
    assert res.names == names and res.solver.success and res.verdict.converged
    # 51 parameters, 45 identifiable: the six platform-frame directions are the dependent ones.
    assert idf.rank == 45 and len(idf.dependent) == 6
    assert all(n.startswith(("dP", "lc_")) for n in idf.dependent)
    model = measurement_model(cfg)
    x_new = poses((cfg.geometry, cfg.workspace), 30, 6)
    for d in (meas.d_mm, kin.inverse(x_new)):
        y_true, y_fit = model.predict(d, eps)[0], model.predict(d, res.model.eps)[0]
        effect = np.abs(y_true - model.predict(d, np.zeros(len(eps)))[0]).max()
        assert effect > 0.3
        assert np.abs(y_fit - y_true).max() < 1e-6 * effect
    # The base estimates against the truth's projection (first order: the projection is linear).
    given = {n: eps[cat.index[n]] / cat.entry(n).to_internal for n in names}
    truth = idf.absorbed_truth(given)
    err = max(abs(res.values[b] - truth[b]) / cat.identification_scale(b) for b in idf.base)
    assert err < 5e-3


def test_commands_predictions_and_held_out_errors_carry_the_position(hexcfg):
    """A model's commands put its own exact chain's target frame (position and orientation) at the
    target; the nominal model's commands miss a machine with errors by a fraction of a mm."""
    from psu_opt.compensation import commands, predict_frames, predict_poses
    from psu_opt.manipulator import ManipulatorModel
    from psu_opt.validation import held_out_errors, measured_errors
    cat = Catalog(SPEC, TARGETS)
    names = cat.subset("standard")
    eps = true_errors(cat, names, np.random.default_rng(2))
    truth = ManipulatorModel(hexcfg, errors=tuple((n, float(eps[cat.index[n]])) for n in names))
    nominal = ManipulatorModel.nominal(hexcfg)
    x = poses((hexcfg.geometry, hexcfg.workspace), 15, 8)
    for model in (truth, nominal):
        d = commands(model, x)
        np.testing.assert_allclose(predict_poses(model, d), GOUGH_STEWART.poses_to_output(x), atol=1e-9)
        R, p = predict_frames(model, d)
        np.testing.assert_allclose(p, x[:, :3], atol=1e-9)
        np.testing.assert_allclose(R, rot_zyx(x[:, 3:]), atol=1e-12)
    # The truth's commands equal the export's closed form (the target frame of target_frame()).
    doc, _ = GOUGH_STEWART.export(truth, False, None)
    np.testing.assert_allclose(commands(truth, x), gs_export.reference_commands(doc, x), atol=1e-9)
    fitted, platform = held_out_errors(truth, truth, x)
    assert fitted.position_mm.max() < 1e-9 and platform.position_mm.max() < 1e-9
    assert fitted.geodesic_deg.max() < 1e-9 and np.abs(platform.coordinates).max() < 1e-9
    assert measured_errors(truth, truth, x).position_mm.max() < 1e-9
    miss, _ = held_out_errors(truth, nominal, x)
    assert 0.01 < miss.position_mm.max() < 5.0
    assert fitted.units == ("mm",) * 3 + ("deg",) * 3
