"""Exact erroneous chain versus the screw-theory linear model, and physical checks."""

import numpy as np
import pytest

from psu_opt.mechanisms.psu_s.screw_model import linear_model
from psu_opt.numerics import inactive_errors, pose_error_twist
from psu_opt.mechanisms.psu_s.chain import chain_of
from psu_opt.exceptions import ChainNotClosed, InputError
from psu_opt.cli import main
from tests.conftest import PAPER_CONFIG, POSES, assert_one_line as _one_line, random_angles

E_Z = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def chain(cfg):
    return chain_of(cfg)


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
    with pytest.raises(ChainNotClosed, match="the exact chain did not close") if failed.any() else _nothing():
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
    with pytest.raises(ChainNotClosed, match=r"pose 0 \(d = .*\): the exact chain did not close") as err:
        chain.pose(d, eps)
    assert (err.value.pose, err.value.index) == ("pose 0", 0) and np.allclose(err.value.values, d[0])
    assert err.value.residual > 0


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


# The catalog listing and simulate (issue 24): every entry listed with the scale the prior uses, and
# no given error that the simulated data cannot show is dropped in silence.

def _listing(capsys, argv):
    """``errors``'s rows by name: (unit, tolerance, where the tolerance is from, effect)."""
    from psu_opt.cli import main

    assert main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    return {line[:12].strip(): (line[36:40].strip(), line[41:50].strip(), line[51:58].strip(), line[60:])
            for line in out[1:-1]}, out[-1]


def test_the_listing_has_every_entry_and_a_tolerance_for_each(capsys, cfg, tmp_path):
    import yaml

    from psu_opt.catalog import REGISTRATION_NAMES
    from psu_opt.mechanisms import build_catalog
    from tests.conftest import PAPER_CONFIG

    rows, last = _listing(capsys, ["errors"])
    cat = build_catalog(cfg)
    assert list(rows) == cat.names and set(REGISTRATION_NAMES) <= set(rows)
    assert last.startswith(f"{len(cat.names)} entries (full)") and "reg_* included" in last
    for name, (unit, tol, source, _) in rows.items():  # no blank: the scale the prior uses, and its source
        assert float(tol) == cat.identification_scale(name) > 0 and source in ("Table 4", "default"), name
        assert unit == cat.entry(name).unit
    assert rows["dd_1"][1:3] == ("0.1", "default") and rows["dd_3"][1:3] == ("0.1", "default")
    assert rows["dx01_1"][1:3] == ("0.2", "Table 4") and rows["dl_2"][3] == "acts"
    assert rows["reg_x"][1:3] == ("1", "default") and rows["reg_g"][1:3] == ("0.05", "default")
    assert "target readings only" in rows["reg_y"][3] and "orientation data only" in rows["frame_a"][3]
    doc = yaml.safe_load(PAPER_CONFIG.read_text())
    doc["tolerances"] = {"dd_2": 0.25, "reg_z": 2.0, "dx01_1": 0.3}
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(doc))
    rows, _ = _listing(capsys, ["errors", "--config", str(path)])
    assert rows["dd_2"][1:3] == ("0.25", "config") and rows["reg_z"][1:3] == ("2", "config")
    assert rows["dx01_1"][1:3] == ("0.3", "config") and rows["dd_1"][1:3] == ("0.1", "default")
    rows, last = _listing(capsys, ["errors", "--subset", "paper-26"])
    assert len(rows) == 26 and not set(REGISTRATION_NAMES) & set(rows) and last.startswith("26 entries (paper-26)")


def _simulate(tmp_path, capsys, errors: str, kind: str, name: str):
    from psu_opt.cli import main
    from tests.conftest import PAPER_CONFIG, ROOT

    e, out = tmp_path / f"{name}.yaml", tmp_path / f"{name}.csv"
    e.write_text(errors)
    code = main(["simulate", str(PAPER_CONFIG), str(ROOT / "tests" / "data" / "schema1" / "poses.csv"), "--errors",
                 str(e), "--out", str(out), "--kind", kind, "--noise-mm", "0"])
    return code, capsys.readouterr().err, out


@pytest.mark.parametrize("kind", ["points", "mixed"])
def test_simulate_applies_a_registration_error_to_the_target_readings(tmp_path, capsys, cfg, kind):
    import csv

    def read_table(path):
        rows = list(csv.DictReader(path.open()))
        return type("T", (), {"matrix": lambda self, c: np.array([[float(r[k]) for k in c] for r in rows])})()

    base = _simulate(tmp_path, capsys, "errors: {dd_1: 0.4}\n", kind, "base")
    moved = _simulate(tmp_path, capsys, "errors: {dd_1: 0.4, reg_x: 5.0, reg_z: -2.0}\n", kind, "moved")
    assert base[0] == moved[0] == 0
    cols = ["x_mm", "y_mm", "z_mm"]
    shift = read_table(moved[2]).matrix(cols) - read_table(base[2]).matrix(cols)
    # The base frame the readings refer to is displaced by (5, 0, -2) mm: in tracker axes, R_t^T of that.
    expected = np.asarray(cfg.tracker.registration.rotation_array()).T @ np.array([5.0, 0.0, -2.0])
    assert np.abs(shift - expected).max() < 1e-6
    rotated = _simulate(tmp_path, capsys, "errors: {dd_1: 0.4, reg_g: 0.1}\n", kind, "rotated")
    assert np.abs(read_table(rotated[2]).matrix(cols) - read_table(base[2]).matrix(cols)).max() > 0.1


@pytest.mark.parametrize("errors, kind, match", [
    ("errors: {dd_1: 0.4, reg_x: 5.0}\n", "orientation", r"reg_x: a registration error acts on target readings only"),
    ("errors: {reg_b: 0.02}\n", "orientation", r"reg_b: a registration error acts on target readings only"),
    ("errors: {dd_1: 0.4, frame_g: 0.1}\n", "points", r"frame_g: the measured-frame rotation acts on orientation"),
])
def test_simulate_refuses_an_error_its_kind_of_data_cannot_show(tmp_path, capsys, errors, kind, match):
    import re

    code, err, out = _simulate(tmp_path, capsys, errors, kind, "e")
    assert code == 2 and err.count("\n") == 1 and re.search(r"e\.yaml: errors: " + match, err), err
    assert not out.exists()
    # A zero entry shows nothing either way, and is no reason to refuse.
    assert _simulate(tmp_path, capsys, errors.replace("5.0", "0").replace("0.02", "0").replace("0.1", "0"),
                     kind, "zero")[0] == 0


@pytest.mark.parametrize("text, match", [
    ("errors: {dd_1: 0.4}\n1: 2\nfoo: 3\n", r"e\.yaml: 1: unknown key \(expected: errors, description\)"),
    ("errors: {dd_1: 0.4, 7: 1.0}\n", r"e\.yaml: errors: 7: unknown error name"),
    ("errors: {dd_1: [" + ", ".join(["1"] * 5000) + "]}\n", r"dd_1: expected a finite number, got \[1, 1, 1"),
    ("errors: {" + "x" * 1000 + ": 1}\n", r"errors: x{60}\.\.\.: unknown error name$"),
], ids=["mixed-top-keys", "number-key", "long-list", "long-key"])
def test_errors_file_keys_and_values_of_any_kind_are_one_short_line(tmp_path, text, match, cfg):
    import re

    from psu_opt.mechanisms import build_catalog
    from psu_opt.catalog import load_errors

    path = tmp_path / "e.yaml"
    path.write_text(text)
    with pytest.raises(InputError) as err:
        load_errors(path, build_catalog(cfg))
    assert re.search(match, str(err.value)) and len(str(err.value)) < 200, str(err.value)


def test_only_dh0_enters_its_displacement_with_the_opposite_sign(cfg):
    from psu_opt.mechanisms import build_catalog
    cat = build_catalog(cfg)
    signs = {e.name: e.sign for e in cat.entries}
    assert signs["dh0"] == -1.0
    assert {n for n, s in signs.items() if s != 1.0} == {"dh0"}


def test_an_error_value_of_400_digits_or_beyond_any_geometric_error_is_refused(tmp_path, capsys):
    errs = tmp_path / "e.yaml"
    errs.write_text("errors: {dl_1: " + "9" * 400 + "}\n")
    _one_line(capsys, main(["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(errs), "--out",
                            str(tmp_path / "d.csv")]), r"dl_1: expected a finite number")
    errs.write_text("errors: {dl_1: 1.0e+6}\n")
    _one_line(capsys, main(["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(errs), "--out",
                            str(tmp_path / "d.csv")]), r"dl_1: 1e\+06 mm is beyond any geometric error")
