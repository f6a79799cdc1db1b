"""Issue 26's "What must hold (tests)" for the Gough-Stewart hexapod, against tests/hexapod_truth.py,
a hexapod written from the textbook equations without psu_opt (its own leg equations, Newton
forward solve, Rz Ry Rx, target-frame fit and maximum-likelihood calibration).

tests/test_gough_stewart.py checks the package's parts one by one (kinematics on tests/data's copy
of the geometry, the chain against the leg equations, the identifiability of the linear model, the
export against the exact chain); this file checks the user's path end to end: configs/hexapod.yaml,
measurement files of the independent machine, ``calibrate``, ``compensate`` and ``export``, and the
machine driven with the commands.

The registration is ``fixed`` (known) where poses are compared with the truth's: with
``translation`` or ``full`` the base frame is defined by the gauge (B_1 at its nominal position),
not by the registration, so the truth's base frame and the model's differ by the truth's dB1 (the
noise-free test checks that this is exactly the difference).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.config import load_config
from psu_opt.identification import identify
from psu_opt.mechanisms import build_catalog, nominal_kinematics
from psu_opt.measurement.kinds import read_measurements
from tests import hexapod_truth as truth
from tests.hexapod_truth import Hexapod, parameter_names, rotation

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "hexapod.yaml"
NOISE_MM = 0.015
AXES = ("px_mm", "py_mm", "pz_mm", "rx_deg", "ry_deg", "rz_deg")


@pytest.fixture(scope="module")
def raw():
    return yaml.safe_load(CONFIG.read_text())


@pytest.fixture(scope="module")
def nominal(raw):
    g, tr = raw["geometry"], raw["tracker"]
    return Hexapod.nominal(g["base_joints_mm"], g["platform_joints_mm"], list(tr["targets_mm"].values()),
                           Q=tr["registration"]["rotation"], c=tr["registration"]["translation_mm"])


def box(raw):
    """The workspace's (low, high), internal units (mm, rad)."""
    w = raw["workspace"]
    lo = np.array([w[a][0] if a.endswith("mm") else np.radians(w[a][0]) for a in AXES])
    hi = np.array([w[a][1] if a.endswith("mm") else np.radians(w[a][1]) for a in AXES])
    return lo, hi


def workspace_poses(raw, n, rng):
    lo, hi = box(raw)
    return rng.uniform(lo, hi, size=(n, 6))


def write_config(raw, path, estimate="fixed", prior="none"):
    data = yaml.safe_load(yaml.safe_dump(raw))
    data["tracker"]["registration"]["estimate"] = estimate
    data["identification"] = {"prior": prior}
    path.write_text(yaml.safe_dump(data))
    return path


def write_measurements(path, d, readings, target_names):
    """The contract's measurement CSV: pose,d1_mm..d6_mm,target,x_mm,y_mm,z_mm (full precision)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["pose"] + [f"d{i}_mm" for i in range(1, 7)] + ["target", "x_mm", "y_mm", "z_mm"])
        for n in range(len(d)):
            for j, t in enumerate(target_names):
                w.writerow([f"P{n + 1}"] + [repr(float(v)) for v in d[n]] + [t] + [repr(float(v)) for v in readings[n, j]])
    return path


def write_targets(path, poses):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(list(AXES))
        for x in poses:
            w.writerow([repr(float(v)) for v in np.concatenate([x[:3], np.degrees(x[3:])])])
    return path


def read_commands(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == list(AXES) + [f"d{i}_mm" for i in range(1, 7)]
    return np.array(rows[1:], dtype=float)


def tolerances(config, names):
    """Each parameter's tolerance (its identification scale: the target offsets have none and get
    the catalog's default scale, 0.1 mm)."""
    cat = build_catalog(config)
    return np.array([cat.identification_scale(n) for n in names])


def test_the_contracts_tolerances(raw, tmp_path):
    """The tolerances the tests scale by are the contract's: 0.1 mm for joints, 0.5 mm for zeros
    (and the 0.1 mm the truth draws its target offsets within)."""
    cfg = load_config(CONFIG)
    names = parameter_names(tuple(raw["tracker"]["targets_mm"]))
    tol = dict(zip(names, tolerances(cfg, names)))
    assert {tol[n] for n in names if n.startswith(("dB", "dP"))} == {0.1}
    assert {tol[n] for n in names if n.startswith("dl")} == {0.5}
    assert {tol[n] for n in names if n.startswith("lc_")} == {0.1}


# ---- kinematics ---------------------------------------------------------------------------------

def test_forward_after_inverse_returns_the_pose_across_the_workspace(raw, nominal):
    """psu_opt's nominal kinematics of configs/hexapod.yaml: forward(inverse(x)) = x to 1e-9 mm and
    1e-9 deg at seeded random poses and at the 64 corners of the workspace box; its inverse is the
    independent closed form to round-off, and the independent Newton inverts psu_opt's inverse."""
    kin = nominal_kinematics(load_config(CONFIG))
    lo, hi = box(raw)
    corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(6, -1).T
    x = np.concatenate([workspace_poses(raw, 500, np.random.default_rng(2601)), corners])
    d = kin.inverse(x)
    back = kin.forward(d)
    assert np.abs(back[:, :3] - x[:, :3]).max() < 1e-9  # mm
    assert np.degrees(np.abs(back[:, 3:] - x[:, 3:])).max() < 1e-9  # deg
    # The closed form |p + R P_i - B_i| (dl = 0), R = Rz Ry Rx as matrix products: round-off.
    closed = nominal.inverse(x)
    assert np.abs(d - closed).max() < 1e-12 * np.abs(closed).max()
    # The independent forward solve, from the workspace's centre, finds psu_opt's poses back.
    centre = (lo + hi) / 2
    assert np.abs(nominal.forward(d, centre) - x).max() < 1e-10


# ---- identification from noise-free readings ------------------------------------------------------

@pytest.mark.parametrize("estimate, n_reg, gauge", [
    ("fixed", 0, []),
    ("translation", 3, ["dB1_x", "dB1_y", "dB1_z"]),
    ("full", 6, ["dB1_x", "dB1_y", "dB1_z", "dB2_x", "dB2_z", "dB3_z"]),
])
def test_noise_free_readings_recover_the_identifiable_combinations(raw, nominal, tmp_path, estimate, n_reg, gauge):
    """Tolerance-sized errors in every B, P, dl and target offset; noise-free readings at 60 poses.

    psu_opt reports 45 identifiable of the 51 (plus the registration's 3 or 6 when it is estimated),
    six dependent platform-frame directions, and the base's gauge; each reported null combination
    is a rigid motion of the platform frame (with the base's against the registration). Exactly
    (not to first order), the fit is the truth moved into psu_opt's gauge: the platform frame
    moved rigidly until the six dependent components vanish, and for ``translation`` the base
    frame shifted by -dB1 (the registration's translation taking up +dB1): every estimate to 1e-8
    of its tolerance."""
    cfg = load_config(write_config(raw, tmp_path / "cfg.yaml", estimate))
    targets = tuple(raw["tracker"]["targets_mm"])
    machine = nominal.with_random_errors(np.random.default_rng(26))
    x = workspace_poses(raw, 60, np.random.default_rng(27))
    d = machine.inverse(x)
    meas = read_measurements(write_measurements(tmp_path / "m.csv", d, machine.readings(x), targets), cfg)
    res = identify(cfg, meas)
    assert res.solver.success and res.verdict.converged
    idf = res.identifiability
    names = parameter_names(targets)
    assert len(idf.names) == 51 + n_reg and set(idf.names) == set(names) | {n for n in idf.names if n.startswith("reg_")}
    assert idf.rank == 45 and list(idf.gauge) == gauge
    assert len(idf.dependent) == 6 + len(gauge)
    platform_dependent = [n for n in idf.dependent if n not in gauge]
    assert all(n.startswith(("dP", "lc_")) for n in platform_dependent)

    # Each reported combination v = e_dep - sum c_i e_i (user units) is a rigid motion of the
    # platform frame, dP_i = a + w x P_i with dt_j = a + w x t_j (the fixed case: all of them).
    if estimate == "fixed":
        rigid = []
        for k in range(6):
            a, w = np.eye(6)[k, :3], np.eye(6)[k, 3:]
            m = nominal.with_params(np.zeros(51))
            rigid.append(truth.platform_frame_moved(m, np.eye(3) + np.cross(np.eye(3), w), a).params())
        rigid = np.array(rigid).T  # (51, 6), first order in (a, w)
        for dep in idf.dependent:
            v = np.zeros(51)
            v[names.index(dep)] = 1.0
            for n, c in idf.combinations[dep]:
                v[names.index(n)] -= c
            coef = np.linalg.lstsq(rigid, v, rcond=None)[0]
            assert np.abs(rigid @ coef - v).max() < 1e-8 * np.abs(v).max(), dep

    # The exact gauge: the truth in psu_opt's base and platform frames.
    moved = machine
    if estimate == "translation":
        moved = truth.base_frame_moved(machine, -machine.dB[0])
    if estimate != "full":
        moved = truth.in_platform_gauge(moved, platform_dependent)
        want = dict(zip(names, moved.params()))
        tol = dict(zip(names, tolerances(cfg, names)))
        for n in idf.dependent:
            assert res.values.get(n, 0.0) == 0.0 and abs(want[n]) < 1e-12
        err = {b: abs(res.values[b] - want[b]) / tol[b] for b in idf.base if b in tol}
        assert max(err.values()) < 1e-8, max(err.items(), key=lambda kv: kv[1])
        if estimate == "translation":  # the registration took up the base's shift
            for k, a in enumerate("xyz"):
                assert abs(res.values[f"reg_{a}"] - machine.dB[0, k]) < 1e-8 * 0.1
        # To first order only: psu_opt's linear absorption of the truth (a rigid motion of ~1e-3 rad
        # is not linear in the parameters: 1e-4 tolerances of second order).
        absorbed = idf.absorbed_truth(dict(zip(names, machine.params())))
        lin = max(abs(absorbed[b] - want[b]) / tol[b] for b in idf.base if b in tol)
        assert lin < 5e-3
    # However the gauge: the fit reproduces the noise-free readings.
    assert res.residuals.rms < 1e-9


# ---- noise: the reported sigma against the spread over seeds -----------------------------------

@pytest.mark.parametrize("n_seeds, band", [
    pytest.param(12, (0.7, 1.3), id="12-seeds"),  # the default suite's: an RMS of 12 draws is 1 +/- 0.2
    pytest.param(50, (0.8, 1.2), id="50-seeds", marks=pytest.mark.slow),  # the issue's: 1 +/- 0.1
])
def test_with_noise_and_no_prior_the_estimates_scatter_as_their_sigma(raw, nominal, tmp_path, n_seeds, band):
    """One machine with tolerance-sized errors, 60 fixed poses, ``prior: none``; ``n_seeds`` noise
    draws (sigma 0.015 mm). For every base parameter (psu_opt's gauge; the truth moved into it
    exactly, as above): z = (estimate - truth) / reported sigma.

    - Each estimate within 3 sigma: over the 45 x n_seeds draws at least 99 % are (a Gaussian gives
      99.73 %; "every one" would fail by chance in about 6 of 2250 draws), and none beyond 5 sigma.
    - The spread: per parameter the RMS over seeds of (estimate - truth) over the mean reported
      sigma, its median across parameters in ``band`` ([0.8, 1.2] for 50 seeds: the RMS of 50
      draws is 1 +/- 0.1 where the sigma is right; a wrong sigma or a bias moves the median from 1).
      The 50-seed run is marked slow (about a minute on two shared cores): ``pytest -m slow``.
    """
    cfg = load_config(write_config(raw, tmp_path / "cfg.yaml"))
    targets = tuple(raw["tracker"]["targets_mm"])
    names = parameter_names(targets)
    machine = nominal.with_random_errors(np.random.default_rng(31))
    x = workspace_poses(raw, 60, np.random.default_rng(32))
    d = machine.inverse(x)
    want = None
    dev, sig = [], []
    for seed in range(n_seeds):
        y = machine.readings(x, NOISE_MM, np.random.default_rng(1000 + seed))
        res = identify(cfg, read_measurements(write_measurements(tmp_path / "m.csv", d, y, targets), cfg))
        assert res.solver.success and res.verdict.converged, res.solver.status
        base = res.identifiability.base
        if want is None:
            want = dict(zip(names, truth.in_platform_gauge(machine, res.identifiability.dependent).params()))
            first = base
        assert base == first
        dev.append([res.values[b] - want[b] for b in base])
        sig.append([res.std[b] for b in base])
    dev, sig = np.array(dev), np.array(sig)
    z = dev / sig
    assert np.mean(np.abs(z) <= 3.0) >= 0.99, np.mean(np.abs(z) <= 3.0)
    assert np.abs(z).max() < 5.0
    ratio = np.sqrt(np.mean(dev ** 2, axis=0)) / sig.mean(axis=0)
    assert band[0] <= np.median(ratio) <= band[1], np.median(ratio)
    # The reported sigma hardly moves between draws (it is the data's, not the noise's).
    assert (sig.std(axis=0) / sig.mean(axis=0)).max() < 0.05


# ---- compensation of the independent machine, and the export ------------------------------------

@pytest.fixture(scope="module")
def lab(raw, nominal, tmp_path_factory):
    """A new user's session on the independent machine: 60 poses read by the tracker (noise
    0.015 mm), ``calibrate``, ``compensate`` 25 held-out target poses and ``export`` (json and
    yaml), all through the CLI."""
    w = tmp_path_factory.mktemp("lab")
    rng = np.random.default_rng(2626)
    machine = nominal.with_random_errors(rng)
    x = workspace_poses(raw, 60, rng)
    d = machine.inverse(x)
    y = machine.readings(x, NOISE_MM, rng)
    held_out = workspace_poses(raw, 25, rng)
    cfg = write_config(raw, w / "cfg.yaml")
    write_measurements(w / "m.csv", d, y, tuple(raw["tracker"]["targets_mm"]))
    write_targets(w / "targets.csv", held_out)
    assert main(["calibrate", str(cfg), str(w / "m.csv"), "--out", str(w / "model.yaml"), "-q"]) == 0
    assert main(["compensate", str(w / "model.yaml"), str(w / "targets.csv"), "--out", str(w / "cmd.csv"), "-q"]) == 0
    for fmt in ("json", "yaml"):
        assert main(["export", str(w / "model.yaml"), "--format", fmt, "--out", str(w / f"export.{fmt}"), "-q"]) == 0
    return dict(dir=w, machine=machine, x=x, d=d, y=y, held_out=held_out, commands=read_commands(w / "cmd.csv"))


def signed_errors(machine, d, target_poses):
    """(N, 6) the target frame's position error (mm) and rotation vector (rad) at the commands d."""
    x = machine.forward(d, target_poses)
    R, p = machine.target_frame(x)
    M = np.swapaxes(rotation(target_poses[:, 3:]), 1, 2) @ R
    w = np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], axis=1) / 2
    return np.concatenate([p - target_poses[:, :3], w], axis=1)


def test_compensation_drives_the_independent_hexapod_to_the_noise_floor(lab, nominal):
    """The commands of ``compensate`` drive the truth machine; the frame fitted to where its targets
    end up is compared with the target poses (position of O' in mm, geodesic orientation in deg).

    The noise floor is what the readings allow: the truth-side maximum-likelihood calibration of
    the same readings (hexapod_truth.fit, the same 51 parameters, its own code) compensated
    exactly. psu_opt's held-out errors equal that best fit's to 1e-6 mm and 1e-6 deg. And that
    floor is the noise's: the RMS errors are within 3x what the readings' noise predicts (the
    covariance sigma^2 (J^T J)^+ of the truth-side fit propagated to the held-out frames), while
    the nominal commands miss by more than 30x that."""
    machine, x_t = lab["machine"], lab["held_out"]
    cmd = lab["commands"]
    np.testing.assert_allclose(cmd[:, :3], x_t[:, :3], atol=1e-8)
    np.testing.assert_allclose(cmd[:, 3:6], np.degrees(x_t[:, 3:]), atol=1e-8)
    pos, ang = truth.frame_errors(machine, cmd[:, 6:], x_t, x_t)
    best, J = truth.fit(nominal, lab["d"], lab["y"], lab["x"])
    pos_best, ang_best = truth.frame_errors(machine, best.commands(x_t), x_t, x_t)
    assert np.abs(pos - pos_best).max() < 1e-6 and np.abs(ang - ang_best).max() < 1e-6
    # The propagated covariance of the best fit's parameters, to the held-out frames' errors.
    cov = NOISE_MM ** 2 * np.linalg.pinv(J.T @ J, rcond=1e-10, hermitian=True)
    theta = best.params()
    G = []
    for k in range(51):
        h = np.zeros(51)
        h[k] = 1e-4
        plus = signed_errors(machine, nominal.with_params(theta + h).commands(x_t), x_t)
        minus = signed_errors(machine, nominal.with_params(theta - h).commands(x_t), x_t)
        G.append((plus - minus) / 2e-4)
    G = np.stack(G, axis=-1)  # (N, 6, 51)
    var = np.einsum("nia,ab,nib->ni", G, cov, G)
    predicted_pos = np.sqrt(var[:, :3].sum(axis=1).mean())  # RMS |position error| the noise predicts
    predicted_deg = np.degrees(np.sqrt(var[:, 3:].sum(axis=1).mean()))
    rms_pos, rms_deg = np.sqrt(np.mean(pos ** 2)), np.sqrt(np.mean(ang ** 2))
    assert rms_pos < 3 * predicted_pos and rms_deg < 3 * predicted_deg, (rms_pos, predicted_pos, rms_deg, predicted_deg)
    # Below one tracker reading's sigma, and far below what the errors do uncompensated.
    assert rms_pos < NOISE_MM
    pos_nom, ang_nom = truth.frame_errors(machine, nominal.commands(x_t), x_t, x_t)
    assert np.sqrt(np.mean(pos_nom ** 2)) > 30 * predicted_pos and np.sqrt(np.mean(ang_nom ** 2)) > 30 * predicted_deg


def export_commands(doc, target_poses):
    """The contract's IK on the exported numbers only: R = R_T F, p = p_T + R_T frame_offset,
    d_i = (|p + R P_i - B_i| - dl_i) / (1 + 1e-6 k_i) (k_i the leg scale error, ppm; 0 when absent)."""
    B, P = np.array(doc["base_joints_mm"]), np.array(doc["platform_joints_mm"])
    dl, F, o = np.array(doc["leg_zero_mm"]), np.array(doc["frame_rotation"]), np.array(doc["frame_offset_mm"])
    k = np.array(doc.get("leg_scale_ppm", [0.0] * 6))
    R_T, p_T = rotation(target_poses[:, 3:]), target_poses[:, :3]
    R, p = R_T @ F, p_T + R_T @ o
    return (np.linalg.norm(p[:, None] + np.einsum("nij,lj->nli", R, P) - B, axis=2) - dl) / (1 + 1e-6 * k)


def test_the_exports_ik_reproduces_compensate(lab):
    """The exported geometry, through the contract's IK formula (the export and nothing else),
    gives the commands of ``compensate`` to 1e-6 mm, json and yaml alike; the standard set has no
    leg scale error."""
    doc = json.loads((lab["dir"] / "export.json").read_text())
    assert doc["schema"] == "psu_opt.export.gough_stewart/1"
    assert np.allclose(doc.get("leg_scale_ppm", [0.0] * 6), 0.0)
    x_t, cmd = lab["held_out"], lab["commands"]
    assert np.abs(export_commands(doc, x_t) - cmd[:, 6:]).max() < 1e-6
    doc_yaml = yaml.safe_load((lab["dir"] / "export.yaml").read_text())
    assert np.abs(export_commands(doc_yaml, x_t) - cmd[:, 6:]).max() < 1e-6
    # The export is of the calibrated machine, not the nominal one: the nominal IK misses by far more.
    assert np.abs(lab["machine"].with_params(np.zeros(51)).inverse(x_t) - cmd[:, 6:]).max() > 1e-2
