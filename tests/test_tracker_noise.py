"""The tracker's own error model (``tracker.noise``) and per-reading uncertainties (``ux_mm,uy_mm,uz_mm``).

Each reading is weighted by its own 3x3 covariance (radial and transverse about the beam, in the
tracker frame), ``simulate`` draws from it, ``plan`` whitens its candidates by it; the isotropic
``noise_std_mm`` path is unchanged to the last bit.
"""

import copy
import csv
import dataclasses

import numpy as np
import pytest

from psu_opt.config import config_from_dict, config_to_dict, load_config
from psu_opt.exceptions import InputError
from psu_opt.identification import identify
from psu_opt.identification.problem import identification_scales
from psu_opt.measurement import TARGETS, read_measurements, simulate, write_measurements
from psu_opt.mechanisms import build_catalog
from tests.conftest import (PAPER_CONFIG, ROOT, TABLE5_GIVEN, assert_refused as _refused, with_identification,
                            with_registration, workspace_poses)

#: A datasheet's MPE: transverse +/-(15 um + 6 um/m), radial +/-10 um, as 1 sigma (half the MPE).
MODEL = {"radial_mm": 0.005, "transverse_mm": 0.0075, "transverse_per_m_mm": 0.003}


def _dict(noise=MODEL, **extra):
    d = config_to_dict(load_config(PAPER_CONFIG))
    del d["tracker"]["noise_std_mm"]
    d["tracker"]["noise"] = {**noise, **extra}
    return d


def _cfg(noise=MODEL, **extra):
    return config_from_dict(_dict(noise, **extra), "cfg.yaml")


def _fitting(cfg):
    """The paper's setting (registration known), plain least squares."""
    return with_identification(with_registration(cfg, "fixed"), prior="none")


# ---- the config ----------------------------------------------------------------------------------

def test_the_config_reads_the_model_and_writes_it_back():
    cfg = _cfg(radial_per_m_mm=0.001, origin_mm=[10.0, -20.0, 5.0])
    n = cfg.tracker.noise
    assert (n.radial_mm, n.transverse_mm, n.transverse_per_m_mm, n.radial_per_m_mm, n.origin_mm) == \
        (0.005, 0.0075, 0.003, 0.001, (10.0, -20.0, 5.0))
    assert config_from_dict(config_to_dict(cfg), "again.yaml") == cfg
    assert "noise_std_mm" not in config_to_dict(cfg)["tracker"]
    # The one number that stands for it: the RMS per-coordinate sigma at the base origin's range.
    R = np.array(cfg.tracker.registration_rotation)
    L = np.linalg.norm(R.T @ -np.array(cfg.tracker.registration_translation_mm) - n.origin_mm) / 1000
    s_r, s_t = 0.005 + 0.001 * L, 0.0075 + 0.003 * L
    assert cfg.tracker.noise_std_mm == pytest.approx(np.sqrt((s_r ** 2 + 2 * s_t ** 2) / 3), rel=1e-12)
    assert "per-reading covariance (tracker error model" in cfg.tracker.noise_words
    assert load_config(PAPER_CONFIG).tracker.noise is None


@pytest.mark.parametrize("edit, key", [
    (lambda t: t.update(noise_std_mm=0.015), "tracker.noise_std_mm: give exactly one"),
    (lambda t: t.pop("noise"), "tracker.noise_std_mm: give exactly one"),
    (lambda t: t["noise"].pop("transverse_mm"), "tracker.noise.transverse_mm: required key is missing"),
    (lambda t: t["noise"].update(sigma=1), "tracker.noise.sigma: unknown key"),
    (lambda t: t["noise"].update(radial_mm=0), "tracker.noise.radial_mm"),
    (lambda t: t["noise"].update(transverse_per_m_mm=-0.1), "tracker.noise.transverse_per_m_mm"),
    (lambda t: t["noise"].update(origin_mm=[0, 0]), "tracker.noise.origin_mm"),
    (lambda t: t.update(noise=0.01), "tracker.noise: expected a mapping"),
])
def test_config_errors_are_one_line_naming_the_key(edit, key):
    d = _dict()
    edit(d["tracker"])
    with pytest.raises(InputError) as err:
        config_from_dict(d, "cfg.yaml")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("cfg.yaml: ") and key in msg, msg


# ---- the covariance ------------------------------------------------------------------------------

def _independent_cov(p, origin, s):
    """sigma_r^2 along the beam, sigma_t^2 on two perpendicular axes built by cross products."""
    v = p - origin
    L = np.linalg.norm(v) / 1000
    u = v / np.linalg.norm(v)
    a = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(u, a)
    s_r = s["radial_mm"] + s.get("radial_per_m_mm", 0.0) * L
    s_t = s["transverse_mm"] + s["transverse_per_m_mm"] * L
    return s_r ** 2 * np.outer(u, u) + s_t ** 2 * (np.outer(a, a) + np.outer(b, b))


def test_a_readings_covariance_is_the_formula():
    spec = {**MODEL, "radial_per_m_mm": 0.002}
    origin = np.array([300.0, -150.0, 40.0])
    cfg = _cfg(spec, origin_mm=origin.tolist())
    d = workspace_poses(cfg, 4, seed=1)
    meas = simulate(cfg, d, np.zeros(len(build_catalog(cfg))), np.random.default_rng(0))
    cov = TARGETS.covariances(cfg, meas, 3)
    for p, t, x in zip(meas.reading_pose, meas.reading_target, meas.xyz_mm):
        want = _independent_cov(x, origin, spec)
        np.testing.assert_allclose(cov[p, t], want, rtol=0, atol=1e-12 * np.abs(want).max())
    # The isotropic config: sigma^2 I, as before.
    iso = load_config(PAPER_CONFIG)
    assert np.array_equal(TARGETS.covariances(iso, meas, 3), np.broadcast_to(0.015 ** 2 * np.eye(3), (4, 3, 3, 3)))


def test_simulated_scatter_follows_the_beam():
    """Over many seeded draws at one pose, the spread along the beam is sigma_r and across it sigma_t."""
    spec = {"radial_mm": 0.004, "transverse_mm": 0.02, "transverse_per_m_mm": 0.01}
    cfg = _cfg(spec)
    n = 1500
    d = np.repeat(workspace_poses(cfg, 1, seed=2), n, axis=0)
    eps = np.zeros(len(build_catalog(cfg)))
    meas = simulate(cfg, d, eps, np.random.default_rng(11))
    clean = simulate(cfg, d[:1], eps, np.random.default_rng(0), noise_std_mm=0.0).xyz_mm
    xyz = meas.xyz_mm.reshape(n, 3, 3)
    for t in range(3):
        dev = xyz[:, t] - clean[t]
        u = clean[t] / np.linalg.norm(clean[t])
        L = np.linalg.norm(clean[t]) / 1000
        along = dev @ u
        across = dev - np.outer(along, u)
        s_t = spec["transverse_mm"] + spec["transverse_per_m_mm"] * L
        # 1500 draws: a variance is known to about 4 % (1 sigma); 15 % is beyond chance.
        assert np.std(along) == pytest.approx(spec["radial_mm"], rel=0.08)
        assert np.sqrt(np.mean(np.sum(across ** 2, axis=1)) / 2) == pytest.approx(s_t, rel=0.08)
        assert np.std(along) < 0.5 * s_t  # anisotropic indeed


# ---- the fit: the model's weights against an isotropic sigma -------------------------------------

def _parameter_error(res, given):
    """RMS over the base parameters of (identified - recoverable truth) / identification scale."""
    truth = res.identifiability.absorbed_truth(given)
    cat = build_catalog(res.config)
    base = res.identifiability.base
    scale = dict(zip(base, identification_scales(cat, base) / cat.scales(base)))
    return float(np.sqrt(np.mean([((res.values[k] - truth[k]) / scale[k]) ** 2 for k in truth])))


def test_the_models_weights_fit_an_anisotropic_case_at_least_as_well():
    """Readings drawn from a strongly anisotropic model (across the beam 10x along it) are fitted
    with the model's per-reading covariance and with one isotropic sigma (the model's
    representative): the model's weights give the smaller parameter error against the truth, summed
    over seeded repetitions."""
    spec = {"radial_mm": 0.003, "transverse_mm": 0.02, "transverse_per_m_mm": 0.004}
    model = _fitting(_cfg(spec))
    iso = dataclasses.replace(model, tracker=dataclasses.replace(model.tracker, noise=None))
    given = TABLE5_GIVEN
    eps = build_catalog(model).vector(given)
    errs = {"model": [], "iso": []}
    for seed in range(4):
        d = workspace_poses(model, 30, seed=100 + seed)
        meas = simulate(model, d, eps, np.random.default_rng(seed))
        for name, c in (("model", model), ("iso", iso)):
            res = identify(c, meas, "iterated", "paper-26")
            assert res.solver.success, res.solver
            errs[name].append(_parameter_error(res, given))
    ratio = float(np.sqrt(np.mean(np.square(errs["model"])) / np.mean(np.square(errs["iso"]))))
    print(f"parameter error (RMS over base parameters, in identification scales), model weights / isotropic "
          f"sigma {iso.tracker.noise_std_mm:.4g} mm: {ratio:.3f} over {len(errs['iso'])} seeds")
    assert ratio <= 1.0, errs


# ---- per-reading uncertainties in the file --------------------------------------------------------

def _with_u(meas, u):
    return dataclasses.replace(meas, u_mm=np.asarray(u, dtype=float))


def test_uncertainty_columns_round_trip(tmp_path):
    cfg = load_config(PAPER_CONFIG)
    meas = simulate(cfg, workspace_poses(cfg, 3, seed=3), np.zeros(len(build_catalog(cfg))), np.random.default_rng(1))
    u = np.random.default_rng(2).uniform(0.005, 0.05, size=(meas.n_readings, 3))
    path = tmp_path / "m.csv"
    write_measurements(path, _with_u(meas, u), cfg.tracker.target_names)
    assert path.read_text().splitlines()[0].endswith("x_mm,y_mm,z_mm,ux_mm,uy_mm,uz_mm")
    back = read_measurements(path, cfg)
    np.testing.assert_allclose(back.u_mm, u, rtol=0, atol=1e-9)  # written to 1e-9 mm, as the points are
    cov = TARGETS.covariances(cfg, back, 3)
    np.testing.assert_allclose(cov[back.reading_pose, back.reading_target],
                               np.einsum("mi,ij->mij", back.u_mm ** 2, np.eye(3)))
    # A subset keeps them with their readings.
    sub = back.subset(np.array([2, 0]))
    assert sub.u_mm.shape == (sub.n_readings, 3)
    np.testing.assert_array_equal(sub.u_mm, back.u_mm[np.r_[0:3, 6:9]])  # readings keep their file order
    # Without them, the file is written as before.
    write_measurements(path, meas, cfg.tracker.target_names)
    assert "ux_mm" not in path.read_text() and read_measurements(path, cfg).u_mm is None


def test_uncertainty_columns_errors(tmp_path):
    cfg = load_config(PAPER_CONFIG)
    meas = simulate(cfg, workspace_poses(cfg, 2, seed=3), np.zeros(len(build_catalog(cfg))), np.random.default_rng(1))
    path = tmp_path / "m.csv"
    write_measurements(path, _with_u(meas, np.full((meas.n_readings, 3), 0.01)), cfg.tracker.target_names)
    lines = path.read_text().splitlines()
    cut = tmp_path / "cut.csv"
    cut.write_text("\n".join(",".join(r.split(",")[:-1]) for r in lines) + "\n")
    with pytest.raises(InputError, match=r"cut.csv:1: per-reading uncertainties need all of ux_mm, uy_mm, uz_mm; "
                                         r"uz_mm is missing"):
        read_measurements(cut, cfg)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines[:3] + [lines[3].rsplit(",", 1)[0] + ",0"] + lines[4:]) + "\n")
    with pytest.raises(InputError, match=r"bad.csv:4: column 'uz_mm': .* must be positive, got 0"):
        read_measurements(bad, cfg)


def test_a_reading_with_huge_uncertainty_has_no_influence():
    cfg = _fitting(load_config(PAPER_CONFIG))
    eps = build_catalog(cfg).vector(TABLE5_GIVEN)
    meas = simulate(cfg, workspace_poses(cfg, 30, seed=5), eps, np.random.default_rng(5))
    j = 17
    xyz = meas.xyz_mm.copy()
    xyz[j] += [3.0, -2.0, 4.0]  # a blunder
    u = np.full((meas.n_readings, 3), cfg.tracker.noise_std_mm)
    u[j] = 1e6
    spoiled = dataclasses.replace(meas, xyz_mm=xyz, u_mm=u)
    a = identify(cfg, spoiled, "iterated", "paper-26")
    b = identify(cfg, meas.without_lines([int(meas.reading_lines[j])]), "iterated", "paper-26")
    for k in a.identifiability.base:
        assert abs(a.values[k] - b.values[k]) < 1e-6 * b.std[k], k
    # The same uncertainties for every reading are the isotropic fit.
    same = identify(cfg, _with_u(meas, np.full((meas.n_readings, 3), cfg.tracker.noise_std_mm)), "iterated", "paper-26")
    iso = identify(cfg, meas, "iterated", "paper-26")
    for k in iso.identifiability.base:
        assert same.values[k] == pytest.approx(iso.values[k], rel=1e-9, abs=1e-12)


# ---- the isotropic path is unchanged ------------------------------------------------------------

def test_the_isotropic_path_is_as_before():
    """Values computed with the code before the error model (commit 1f9eeb1), same seeds."""
    cfg = _fitting(load_config(PAPER_CONFIG))
    d = workspace_poses(cfg, 20, seed=4)
    m = simulate(cfg, d, build_catalog(cfg).vector(TABLE5_GIVEN), np.random.default_rng(7))
    assert float(m.xyz_mm.sum()) == 152293.69109747146 and float(m.xyz_mm[5, 1]) == -787.685737402027
    res = identify(cfg, m, "iterated", "paper-26")
    before = {"dd_1": (0.5777067266639769, 0.2799500395830556), "dl_1": (1.188341327358499, 0.324833346199835),
              "lc_T1_x": (0.4964784796032022, 0.004116580733034801)}
    for k, (value, std) in before.items():
        assert res.values[k] == pytest.approx(value, rel=1e-12) and res.std[k] == pytest.approx(std, rel=1e-12)
    assert res.residuals.rms == pytest.approx(0.02130514399494759, rel=1e-12)


# ---- plan ---------------------------------------------------------------------------------------

def test_plan_whitens_each_candidate_by_the_model():
    from psu_opt.design.planner import candidate_rows, workspace_candidates
    from psu_opt.measurement import measurement_model

    iso = with_identification(load_config(PAPER_CONFIG), parameters="paper-26")
    model = dataclasses.replace(iso, tracker=dataclasses.replace(iso.tracker, noise=_cfg().tracker.noise))
    ang = workspace_candidates(iso, 6, np.random.default_rng(4))
    rows_iso, base_iso, d = candidate_rows(iso, ang)
    rows, base, _ = candidate_rows(model, ang)
    assert base == base_iso
    tracker = measurement_model(model)
    xyz = tracker.predict(d, np.zeros(tracker.chain.n))[0]
    for k in range(len(d)):
        for t in range(3):
            C = _independent_cov(xyz[k, t], np.zeros(3), MODEL)
            raw = iso.tracker.noise_std_mm * rows_iso[k, 3 * t: 3 * t + 3]
            np.testing.assert_allclose(rows[k, 3 * t: 3 * t + 3], np.linalg.solve(np.linalg.cholesky(C), raw),
                                       rtol=1e-8, atol=1e-8 * np.abs(rows[k]).max())


def test_validation_residuals_carry_each_readings_covariance():
    from psu_opt.manipulator import ManipulatorModel

    cfg = _cfg()
    meas = simulate(cfg, workspace_poses(cfg, 3, seed=6), np.zeros(len(build_catalog(cfg))), np.random.default_rng(3))
    model = ManipulatorModel.nominal(cfg)
    labels = [meas.pose_where(k) for k in range(meas.n_poses)]
    seen = TARGETS.validation_residuals(meas, model, labels, None)
    want = np.array([_independent_cov(x, np.zeros(3), MODEL) for x in meas.xyz_mm])
    np.testing.assert_allclose(seen.covariances, want, rtol=1e-12, atol=1e-18)
    # Its one sigma: the RMS per coordinate over these readings.
    assert seen.sigma == pytest.approx(np.sqrt(np.mean(np.trace(want, axis1=1, axis2=2)) / 3), rel=1e-12)
    iso = load_config(PAPER_CONFIG)
    assert TARGETS.validation_residuals(meas, ManipulatorModel.nominal(iso), labels, None).covariances is None


def _with_columns(path, rows, **columns):
    """``rows`` written to ``path`` with ``columns`` (name -> function of the row index) added."""
    head = list(rows[0]) + list(columns)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        for i, r in enumerate(rows):
            w.writerow([r[h] for h in rows[0]] + [fn(i) for fn in columns.values()])
    return path


@pytest.mark.parametrize("value", ["1e-200", "5e-324", "1e-100"])
@pytest.mark.parametrize("command", ["calibrate", "validate"])
def test_a_vanishing_per_reading_uncertainty_is_refused_by_row(readings, tmp_path, capsys, command, value):
    """ux_mm = 1e-200 is positive but squares to zero: calibrate and validate ended in numpy's
    LinAlgError ("Matrix is not positive definite") with a traceback; 1e-100 gave a RuntimeWarning
    and a fit on NaN. A per-reading sigma is held to the config's noise range, as noise_std_mm is."""
    d, rows = readings
    data = _with_columns(tmp_path / "u.csv", rows, ux_mm=lambda i: value if i == 0 else "0.003",
                         uy_mm=lambda i: "0.003", uz_mm=lambda i: "0.003")
    argv = (["calibrate", PAPER_CONFIG, data, "--out", tmp_path / "m.yaml"] if command == "calibrate"
            else ["validate", ROOT / "tests" / "data" / "schema1" / "model_v1.yaml", data])
    _refused(capsys, ["-q", *argv], r"u\.csv:2: column 'ux_mm': a reading's standard uncertainty must lie in "
                                    r"\[1e-06, 100\] mm")
    assert not (tmp_path / "m.yaml").exists()
