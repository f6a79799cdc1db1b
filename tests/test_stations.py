"""Several tracker stations in one fit (issue 28, docs/interfaces.md "Several tracker stations").

The acceptance case: the same poses read from two tracker placements, each seeing a different
subset of the targets (the legs hide one from each), the base station registered exactly and the
second only roughly (0.3 deg, 5 mm off). Its calibration is held against the best fit the same
readings allow: both registrations exact, i.e. the second station's readings referred to the
base station's frame through its true registration and fitted as one station. The held-out
orientation error must come within 1.3 times the exact case's, and the second station's
estimated correction within 3 sigma of the truth.

Reproduce the ratio: ``python -m pytest -q -s tests/test_stations.py -k held_out`` (it prints it).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.config import Registration, load_config
from psu_opt.exceptions import InputError
from psu_opt.identification import identify
from psu_opt.manipulator import ManipulatorModel, load_model
from psu_opt.measurement import PointMeasurements, read_measurements, simulate
from psu_opt.mechanisms import build_catalog
from psu_opt.rotation import numeric
from psu_opt.validation import held_out_errors
from tests.conftest import (DATA, PAPER_CONFIG, ROOT, TABLE5_GIVEN, assert_refused as _refused, random_angles,
                            with_registration, workspace_poses)

HEXAPOD_CONFIG = ROOT / "configs" / "hexapod.yaml"
#: Station B: the tracker on the other side of the machine, turned 150 deg about z.
B_ROTATION = numeric.matrix_from_euler_xyz(0.0, 0.0, np.radians(150.0))
B_TRANSLATION = np.array([2100.0, 1300.0, -180.0])


def registration(R, t) -> Registration:
    return Registration(tuple(map(tuple, np.asarray(R).tolist())), tuple(np.asarray(t, dtype=float).tolist()))


def rough(reg: Registration) -> Registration:
    """``reg`` 0.3 deg and 5 mm off."""
    R_off = numeric.matrix_from_euler_xyz(*np.radians([0.2, -0.15, 0.17]))
    off = np.array([3.0, -3.5, 1.9])
    return registration(R_off @ reg.rotation_array(), reg.translation_array() + 5.0 * off / np.linalg.norm(off))


def at(cfg, reg: Registration, **tracker):
    return dataclasses.replace(cfg, tracker=dataclasses.replace(
        cfg.tracker, registration_rotation=reg.rotation, registration_translation_mm=reg.translation_mm, **tracker))


def two_stations(cfg, d, eps, reg_b, seed=7):
    """Readings of the poses ``d`` from the config's station A and from station B (registration
    ``reg_b``), each hiding one target per pose (a different one): the two-station record, and
    the same readings with B's referred to A's frame exactly (one station)."""
    rng = np.random.default_rng(seed)
    a = simulate(cfg, d, eps, rng)
    b = simulate(at(cfg, reg_b), d, eps, rng)
    P, T = len(d), len(cfg.tracker.target_names)
    ka = a.reading_target != (np.arange(P) % T)[a.reading_pose]
    kb = b.reading_target != ((np.arange(P) + 1) % T)[b.reading_pose]
    reg_a = cfg.tracker.registration

    def record(yb, **stations):
        return PointMeasurements(
            source="two.csv", pose_ids=tuple(str(i) for i in range(P)) * 2, pose_lines=np.arange(2 * P) + 2,
            d_mm=np.vstack([d, d]), actuator_columns=a.actuator_columns,
            reading_pose=np.concatenate([a.reading_pose[ka], b.reading_pose[kb] + P]),
            reading_target=np.concatenate([a.reading_target[ka], b.reading_target[kb]]),
            xyz_mm=np.vstack([a.xyz_mm[ka], yb[kb]]), reading_lines=np.arange(ka.sum() + kb.sum()) + 2, **stations)

    in_a = (b.xyz_mm @ reg_b.rotation_array().T + reg_b.translation_array() - reg_a.translation_array()) @ reg_a.rotation_array()
    return (record(b.xyz_mm, stations=("A", "B"), pose_station=np.repeat([0, 1], P)), record(in_a))


def true_correction(start: Registration, truth: Registration) -> np.ndarray:
    """The correction (x, y, z mm, a, b, g deg) that takes ``start`` to ``truth``."""
    Rc = start.rotation_array() @ truth.rotation_array().T
    tc = start.translation_array() - Rc @ truth.translation_array()
    ang = np.degrees([np.arctan2(-Rc[1, 2], Rc[2, 2]), np.arcsin(Rc[0, 2]), np.arctan2(-Rc[0, 1], Rc[0, 0])])
    return np.concatenate([tc, ang])


@pytest.fixture(scope="module")
def cfg():
    # The base station registered exactly: its registration as given defines the base frame.
    return with_registration(load_config(PAPER_CONFIG), "fixed")


@pytest.fixture(scope="module")
def campaign(cfg):
    given = dict(TABLE5_GIVEN)
    eps = build_catalog(cfg).vector(given)
    reg_b = registration(B_ROTATION, B_TRANSLATION)
    two, exact = two_stations(cfg, workspace_poses(cfg, 40, seed=3), eps, reg_b)
    start = rough(reg_b)
    fit_two = identify(at(cfg, cfg.tracker.registration, stations=(("B", start),)), two)
    fit_exact = identify(cfg, exact)
    return dict(truth=ManipulatorModel(cfg, tuple(given.items())), reg_b=reg_b, start=start, two=two,
                fit_two=fit_two, fit_exact=fit_exact)


def test_two_stations_held_out_error_within_1_3_of_the_exact_case(cfg, campaign):
    assert campaign["fit_two"].verdict.converged and campaign["fit_exact"].verdict.converged
    poses = random_angles(cfg, 40, np.random.default_rng(5))

    def held(model):
        return float(held_out_errors(campaign["truth"], model, poses)[0].geodesic_rms_deg)

    exact, two = held(campaign["fit_exact"].model), held(campaign["fit_two"].model)
    nominal = held(ManipulatorModel.nominal(cfg))
    print(f"\nheld-out orientation error RMS: two stations {two:.5g} deg, both registrations exact {exact:.5g} deg, "
          f"ratio {two / exact:.4g} (nominal model {nominal:.4g} deg)")
    assert two <= 1.3 * exact
    assert two < 0.05 * nominal


def test_second_station_correction_within_3_sigma_of_the_truth(campaign):
    (c,) = campaign["fit_two"].stations
    assert c.name == "B" and c.started_from == "tracker.stations.B"
    truth = true_correction(campaign["start"], campaign["reg_b"])
    z = (np.array(c.correction) - truth) / np.array(c.std)
    assert np.all(np.abs(z) < 3.0), z
    # The corrected registration is the true one to the same sigma.
    assert np.allclose(c.registration.translation_array(), campaign["reg_b"].translation_array(), atol=0.05)
    assert campaign["fit_two"].model.base_station == "A"


def test_a_station_without_given_values_starts_from_a_rigid_fit(cfg, campaign):
    from tests.conftest import with_identification

    # Least squares (no prior, whose MAP over a base set depends on which of two equivalent entries it names).
    plain = with_identification(cfg, prior="none")
    fit = identify(plain, campaign["two"])
    given = identify(at(plain, cfg.tracker.registration, stations=(("B", campaign["start"]),)), campaign["two"])
    (c,) = fit.stations
    assert c.started_from == "a rigid fit of its readings"
    # The rigid fit to the nominal model is within a few mm; the fit's registration is the truth's.
    assert np.linalg.norm(c.start.translation_array() - campaign["reg_b"].translation_array()) < 20.0
    assert np.allclose(c.registration.translation_array(), campaign["reg_b"].translation_array(), atol=0.05)
    # The same fit (its base set may name another of two equivalent dependent entries): the same predictions.
    from psu_opt.compensation import predict_frames

    d = workspace_poses(cfg, 10, seed=12)
    R1, R2 = predict_frames(fit.model, d)[0], predict_frames(given.model, d)[0]
    assert np.abs(R1 - R2).max() < 1e-8


def test_model_file_records_the_stations_and_validates_at_each(tmp_path, campaign):
    path = tmp_path / "model.yaml"
    campaign["fit_two"].model.save(path)
    model = load_model(path)
    assert model.base_station == "A" and [n for n, _ in model.stations] == ["B"]
    from psu_opt.validation import validate_by_station

    vals = validate_by_station(model, campaign["two"])
    assert [n for n, _ in vals] == ["A", "B"]
    for _, v in vals:
        assert v.rms < 0.03 and 0.5 < v.chi2_per_dof < 1.6
    with pytest.raises(InputError, match="unknown station C"):
        model.at_station("C")


# ---- the command line: files, the station column, bad input -------------------------------------

def _write_cfg(tmp_path, data, name="cfg.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.fixture
def cli_files(tmp_path):
    """A config with station B's registration, poses, errors, and each station's simulated file."""
    data = yaml.safe_load(PAPER_CONFIG.read_text())
    data["tracker"]["registration"]["estimate"] = "fixed"
    data["tracker"]["stations"] = {"B": {"rotation": B_ROTATION.tolist(), "translation_mm": B_TRANSLATION.tolist()}}
    cfg_path = _write_cfg(tmp_path, data)
    cfg = load_config(cfg_path)
    d = workspace_poses(cfg, 16, seed=4)
    poses = tmp_path / "poses.csv"
    poses.write_text("d1_mm,d2_mm,d3_mm\n" + "".join(",".join(f"{v:.9f}" for v in row) + "\n" for row in d))
    errors = tmp_path / "errors.yaml"
    errors.write_text(yaml.safe_dump({"errors": {k: v for k, v in list(TABLE5_GIVEN.items())[:8]}}))
    out = {}
    for name, seed in (("A", 1), ("B", 2)):
        out[name] = tmp_path / f"{name}.csv"
        assert main(["simulate", str(cfg_path), str(poses), "--errors", str(errors), "--out", str(out[name]),
                     "--seed", str(seed), "--station", name]) == 0
    return cfg_path, out, data


def _plain(path, to):
    """``path`` without its station column."""
    lines = path.read_text().splitlines()
    to.parent.mkdir(exist_ok=True)
    to.write_text("\n".join(",".join(line.split(",")[:-1]) for line in lines) + "\n")
    return to


def test_several_files_give_the_fit_of_one_file_with_a_station_column(tmp_path, cli_files, capsys):
    cfg_path, files, _ = cli_files
    joined = tmp_path / "both.csv"
    a, b = files["A"].read_text().splitlines(), files["B"].read_text().splitlines()
    joined.write_text("\n".join(a + b[1:]) + "\n")
    assert main(["calibrate", str(cfg_path), str(joined), "--out", str(tmp_path / "one.yaml")]) == 0
    plain_a, plain_b = _plain(files["A"], tmp_path / "A" / "A.csv"), _plain(files["B"], tmp_path / "B" / "B.csv")
    assert main(["calibrate", str(cfg_path), str(plain_a), str(plain_b), "--out", str(tmp_path / "two.yaml"),
                 "--report", str(tmp_path / "report")]) == 0
    one, two = load_model(tmp_path / "one.yaml"), load_model(tmp_path / "two.yaml")
    assert dict(one.errors).keys() == dict(two.errors).keys()
    assert np.allclose(one.eps, two.eps, atol=1e-9, rtol=0)
    assert np.allclose(dict(one.stations)["B"].translation_array(), dict(two.stations)["B"].translation_array(), atol=1e-9)
    report = (tmp_path / "report" / "report.md").read_text()
    assert "## Tracker stations" in report and "Base station: A" in report
    capsys.readouterr()
    assert main(["validate", str(tmp_path / "two.yaml"), str(plain_a), str(plain_b)]) == 0
    # Each station's predicted accuracy beside its measured error, as for one station's data.
    assert capsys.readouterr().out.count("predicted accuracy against the measured error") == 2
    # The report by station: each station's part is that station's own validation.
    assert main(["validate", str(tmp_path / "two.yaml"), str(plain_a), str(plain_b), "-q",
                 "--report", str(tmp_path / "val")]) == 0
    import json

    res = json.loads((tmp_path / "val" / "results.json").read_text())
    assert [row["station"] for row in res["by_station"]] == ["A", "B"]
    assert (tmp_path / "val" / "errors_1_A.png").exists() and (tmp_path / "val" / "errors_2_B.png").exists()
    text = (tmp_path / "val" / "report.md").read_text()
    assert "## Residuals by station" in text and "## Station A" in text and "## Station B" in text
    assert main(["validate", str(tmp_path / "two.yaml"), str(plain_a), "-q", "--report", str(tmp_path / "val_a")]) == 0
    alone = json.loads((tmp_path / "val_a" / "results.json").read_text())
    by = res["stations"]["A"]
    assert by["rms"] == pytest.approx(alone["rms"], rel=1e-12) and by["poses"] == alone["poses"]
    assert by["after"] == alone["after"] and by["data"] == str(plain_a)
    assert res["by_station"][0]["rms"] == pytest.approx(by["rms"], rel=1e-12)


def test_a_station_column_with_one_station_gives_todays_results(tmp_path, cli_files):
    cfg_path, files, data = cli_files
    del data["tracker"]["stations"]
    plain_cfg = _write_cfg(tmp_path, data, "plain.yaml")
    plain = _plain(files["A"], tmp_path / "plain.csv")
    assert main(["calibrate", str(plain_cfg), str(files["A"]), "--out", str(tmp_path / "col.yaml")]) == 0
    assert main(["calibrate", str(plain_cfg), str(plain), "--out", str(tmp_path / "none.yaml")]) == 0
    col, none = load_model(tmp_path / "col.yaml"), load_model(tmp_path / "none.yaml")
    assert col.errors == none.errors and col.std == none.std
    meas = read_measurements(files["A"], load_config(plain_cfg))
    assert meas.stations == ("A",)


@pytest.mark.parametrize("case", ["base_in_stations", "unknown_base", "too_few", "unknown_at_validate",
                                  "orientation"])
def test_bad_station_input_is_one_line_status_2(tmp_path, cli_files, capsys, case):
    cfg_path, files, data = cli_files
    args = ["calibrate", str(cfg_path), str(files["A"]), str(files["B"]), "--out", str(tmp_path / "m.yaml")]
    if case == "base_in_stations":
        data["tracker"]["base_station"] = "B"
        args[1] = str(_write_cfg(tmp_path, data, "bad.yaml"))
        expect = "tracker.stations.B"
    elif case == "unknown_base":
        data["tracker"]["base_station"] = "Z"
        del data["tracker"]["stations"]
        args[1] = str(_write_cfg(tmp_path, data, "bad.yaml"))
        expect = "tracker.base_station: Z is not a station"
    elif case == "too_few":
        lines = files["B"].read_text().splitlines()
        files["B"].write_text("\n".join(lines[:3]) + "\n")
        expect = "station B: 2 reading"
    elif case == "unknown_at_validate":
        del data["tracker"]["stations"]
        one = _write_cfg(tmp_path, data, "one.yaml")
        assert main(["calibrate", str(one), str(files["A"]), "--out", str(tmp_path / "a.yaml")]) == 0
        capsys.readouterr()
        args = ["validate", str(tmp_path / "a.yaml"), str(files["A"]), str(files["B"])]
        expect = "unknown station"
    else:
        path = tmp_path / "o.csv"
        path.write_text("pose,d1_mm,d2_mm,d3_mm,psi_deg,theta_deg,phi_deg,station\n1,240,240,240,0,0,0,A\n")
        args = ["calibrate", str(cfg_path), str(path), "--out", str(tmp_path / "m.yaml")]
        expect = "target readings only"
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expect in err[0], err


# ---- the hexapod ---------------------------------------------------------------------------------

def test_hexapod_two_stations_recover_the_second_registration():
    cfg = with_registration(load_config(HEXAPOD_CONFIG), "fixed")
    cat = build_catalog(cfg)
    rng = np.random.default_rng(2)
    names = [n for n in cat.subset(cfg.identification.parameters, where="test") if not n.startswith("reg_")]
    eps_given = {n: float(rng.uniform(-1, 1) * cat.identification_scale(n)) for n in names}
    eps = cat.vector(eps_given)
    from psu_opt.mechanisms import nominal_kinematics, sample_poses

    kin = nominal_kinematics(cfg)
    d = kin.inverse_poses(sample_poses(cfg, 30, np.random.default_rng(8)))
    reg_b = registration(B_ROTATION, cfg.tracker.registration.translation_array() + np.array([400.0, -300.0, 50.0]))
    two, _ = two_stations(cfg, d, eps, reg_b)
    start = rough(reg_b)
    fit = identify(at(cfg, cfg.tracker.registration, stations=(("B", start),)), two, "iterated")
    assert fit.verdict.converged
    (c,) = fit.stations
    z = (np.array(c.correction) - true_correction(start, reg_b)) / np.array(c.std)
    assert np.all(np.abs(z) < 3.0), z


def test_the_fit_does_not_depend_on_where_the_second_station_starts(cfg, campaign):
    """The other stations' registrations have no tolerance: the prior does not weigh them (and its
    weight is chosen with them marginalised), so a rough start and the truth as the start give the
    same fit. A review found the weight 3.9 from a rough start and 6.2 from the truth before."""
    from psu_opt.compensation import predict_frames

    from_truth = identify(at(cfg, cfg.tracker.registration, stations=(("B", campaign["reg_b"]),)), campaign["two"])
    rough_fit = campaign["fit_two"]
    assert rough_fit.identifiability.base == from_truth.identifiability.base
    assert from_truth.solver.prior_weight == pytest.approx(rough_fit.solver.prior_weight, rel=1e-4)
    d = workspace_poses(cfg, 10, seed=12)
    R1, R2 = predict_frames(rough_fit.model, d)[0], predict_frames(from_truth.model, d)[0]
    assert np.abs(R1 - R2).max() < 1e-8
    for name in rough_fit.identifiability.base:
        if "@" not in name:
            assert abs(rough_fit.values[name] - from_truth.values[name]) < 1e-3 * rough_fit.std[name], name


def test_a_station_the_data_lack_is_named_in_a_notice(tmp_path, cli_files, caplog):
    """tracker.stations naming a station that no reading comes from: the fit goes on, and a notice
    says its registration is not used (a fuzz campaign found it passed in silence)."""
    cfg_path, files, data = cli_files
    data["tracker"]["stations"]["C"] = data["tracker"]["stations"]["B"]
    cfg = _write_cfg(tmp_path, data, "with_c.yaml")
    joined = tmp_path / "both.csv"
    a, b = files["A"].read_text().splitlines(), files["B"].read_text().splitlines()
    joined.write_text("\n".join(a + b[1:]) + "\n")
    import logging

    with caplog.at_level(logging.WARNING):
        assert main(["calibrate", str(cfg), str(joined), "--out", str(tmp_path / "m.yaml"), "-q"]) == 0
    notes = [r.getMessage() for r in caplog.records if "tracker.stations names C" in r.getMessage()]
    assert len(notes) == 1 and "not used" in notes[0]


def test_one_named_station_validates_with_an_estimated_registration(tmp_path, cli_files, capsys):
    """A file of one named station (a station column, as import --station writes it) takes
    --estimate-registration like any one station's file (a review found it refused)."""
    cfg_path, files, _ = cli_files
    model = tmp_path / "m.yaml"
    assert main(["calibrate", str(cfg_path), str(files["A"]), str(files["B"]), "--out", str(model), "-q"]) == 0
    capsys.readouterr()
    assert main(["validate", str(model), str(files["A"]), "--estimate-registration", "full", "-q"]) == 0
    named = capsys.readouterr().out
    plain = _plain(files["A"], tmp_path / "plain" / "A.csv")
    assert main(["validate", str(model), str(plain), "--estimate-registration", "full", "-q"]) == 0
    alone = capsys.readouterr().out
    # The same figures as the same readings without the column (the file's name aside).
    strip = lambda text: [line.split(": ", 1)[-1] for line in text.splitlines()[1:]]  # noqa: E731
    assert strip(named) == strip(alone) and "RMS" in named


@pytest.mark.parametrize("name", ["", " ", "a,b", "a\nb"])
def test_simulate_refuses_a_station_name_no_reader_takes(readings, tmp_path, capsys, name):
    """simulate --station '' wrote a station column of empty cells, exit 0: calibrate then refused
    the file ("column 'station' is empty")."""
    d, _ = readings
    _refused(capsys, ["simulate", PAPER_CONFIG, d / "poses.csv", "--errors", DATA / "table5_errors.yaml",
                      "--out", tmp_path / "o.csv", "--station", name],
             r"--station: expected a station name \(printable text without commas")
    assert not (tmp_path / "o.csv").exists()
