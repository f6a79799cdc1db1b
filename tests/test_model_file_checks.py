"""Model files are checked as inputs (issue 36 item 6): the covariance symmetric positive
semi-definite with the identified sigma on its diagonal, the identified set the record's (none
duplicated, missing, extra or out of place), values within the bounds the fit was solved within,
finite sigma of 0 or more, stations that are the calibration's; and a model that psu_opt wrote
itself (a bound active, a second tracker station) loads and gives the same predictions."""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.compensation import predict_rotations
from psu_opt.config import load_config
from psu_opt.exceptions import InputError
from psu_opt.io import dump_yaml
from psu_opt.manipulator import load_model
from psu_opt.mechanisms import build_catalog
from tests.conftest import PAPER_CONFIG, workspace_poses

#: Station B of the two-station model: the tracker across the machine, turned 150 deg about z.
B = {"rotation": [[-0.8660254037844387, -0.5, 0.0], [0.5, -0.8660254037844387, 0.0], [0.0, 0.0, 1.0]],
     "translation_mm": [2100.0, 1300.0, -180.0]}


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """Models ``psu-opt calibrate`` wrote from the example's data: ``plain`` as the example is,
    ``bounded`` with its bounds at 5 tolerances (one active, met to IPOPT's slack), ``stations`` of
    two tracker stations."""
    tmp = tmp_path_factory.mktemp("written")
    assert main(["example", str(tmp / "ex"), "-q"]) == 0
    ex = tmp / "ex"
    cfg = yaml.safe_load((ex / "paper_3psu_s.yaml").read_text())
    cfg["identification"] = {"bound_multiple": 5.0}
    (ex / "bounded.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    del cfg["identification"]
    cfg["tracker"]["stations"] = {"B": B}
    (ex / "two.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    for config, out, seed, extra in (("paper_3psu_s.yaml", "d.csv", 1, []), ("two.yaml", "A.csv", 3, []),
                                     ("two.yaml", "B.csv", 2, ["--station", "B"])):
        assert main(["simulate", str(ex / config), str(ex / "poses_54.csv"), "--errors", str(ex / "table5_errors.yaml"),
                     "--out", str(ex / out), "--seed", str(seed), "-q", *extra]) == 0
    assert main(["calibrate", str(ex / "bounded.yaml"), str(ex / "d.csv"), "--out", str(ex / "bounded_model.yaml"),
                 "-q"]) == 0
    assert main(["calibrate", str(ex / "paper_3psu_s.yaml"), str(ex / "d.csv"), "--out", str(ex / "model.yaml"),
                 "-q"]) == 0
    assert main(["calibrate", str(ex / "two.yaml"), str(ex / "A.csv"), str(ex / "B.csv"), "--out",
                 str(ex / "stations_model.yaml"), "-q"]) == 0
    return {"bounded": ex / "bounded_model.yaml", "plain": ex / "model.yaml", "stations": ex / "stations_model.yaml"}


@functools.lru_cache(maxsize=4)
def _parsed(source) -> dict:
    return yaml.load(source.read_text(), Loader=yaml.CSafeLoader)


def _read(source) -> dict:
    """The model file ``source`` parsed, a fresh copy each time."""
    return copy.deepcopy(_parsed(source))


def _tampered(tmp_path, source, change, name="m.yaml"):
    data = _read(source)
    change(data)
    path = tmp_path / name
    path.write_text(yaml.dump(data, Dumper=yaml.CSafeDumper, sort_keys=False))
    return path


def _refused(path, pattern):
    with pytest.raises(InputError, match=pattern):
        load_model(path)


# ---- what psu_opt wrote loads ----------------------------------------------------------------------

@pytest.mark.parametrize("which", ["bounded", "plain", "stations"])
def test_a_model_calibrate_wrote_loads_round_trips_and_predicts_the_same(written, which, tmp_path):
    path = written[which]
    data = _read(path)
    model = load_model(path)
    if which == "bounded":
        # The bound is met to IPOPT's slack: a value just past 5 tolerances, which a check without
        # that slack refused in a model psu_opt had written itself.
        cat = build_catalog(model.config)
        assert data["solver"]["at_bound"]
        assert any(abs(v) > 5.0 * cat.identification_scale(n) for n, v in model.errors)
    elif which == "stations":
        assert model.base_station == "A" and [n for n, _ in model.stations] == ["B"]
    # Read back and written again, the same text; everything predictions use before identified.
    assert dump_yaml(model.to_dict()) == path.read_text()
    keys = list(data)
    assert keys.index("identified") > max(keys.index(k) for k in ("config", "registration", "parameters", "fixed"))
    if which == "stations":
        assert keys.index("identified") > keys.index("stations") > keys.index("base_station")
    again = tmp_path / "again.yaml"
    model.save(again)
    d = workspace_poses(model.config, 6, seed=5)
    assert np.array_equal(predict_rotations(model, d), predict_rotations(load_model(again), d))
    # identified is a mapping: a YAML tool that sorts its keys changes nothing.
    data["identified"] = dict(sorted(data["identified"].items()))
    sorted_keys = tmp_path / "sorted.yaml"
    sorted_keys.write_text(yaml.dump(data, Dumper=yaml.CSafeDumper, sort_keys=False))
    assert np.array_equal(predict_rotations(model, d), predict_rotations(load_model(sorted_keys), d))


# ---- the covariance --------------------------------------------------------------------------------

def _covariance(data) -> np.ndarray:
    return np.array(data["predicted_accuracy"]["covariance"])


def test_a_covariance_that_is_not_positive_semi_definite_is_refused_by_key(written, tmp_path, capsys):
    def change(data):
        C = _covariance(data)
        # Two parameters correlated beyond 1 (diagonal unchanged): an eigenvalue below 0.
        C[0, 1] = C[1, 0] = 3 * np.sqrt(C[0, 0] * C[1, 1])
        data["predicted_accuracy"]["covariance"] = C.tolist()

    path = _tampered(tmp_path, written["plain"], change)
    _refused(path, r"m\.yaml: predicted_accuracy\.covariance: not positive semi-definite \(smallest eigenvalue -")
    out = tmp_path / "cmd.csv"
    targets = written["plain"].parent / "targets_12.csv"
    assert main(["compensate", str(path), str(targets), "--predicted-error", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "predicted_accuracy.covariance: not positive semi-definite" in err
    assert not out.exists()


def test_an_asymmetric_covariance_is_refused(written, tmp_path):
    def change(data):
        C = _covariance(data)
        C[2, 0] = -C[0, 2] + 0.5 * np.sqrt(C[0, 0] * C[2, 2])
        data["predicted_accuracy"]["covariance"] = C.tolist()

    names = _read(written["plain"])["predicted_accuracy"]["parameters"]
    _refused(_tampered(tmp_path, written["plain"], change),
             rf"predicted_accuracy\.covariance: not symmetric \({names[2]}, {names[0]}|\({names[0]}, {names[2]}")


def test_a_sigma_that_is_not_its_covariance_diagonal_is_refused(written, tmp_path):
    data = _read(written["plain"])
    name = next(iter(data["identified"]))

    def change(d):
        d["identified"][name]["std"] /= 2

    _refused(_tampered(tmp_path, written["plain"], change),
             rf"predicted_accuracy\.covariance: its diagonal is not the identified sigma squared \({name}:")


# ---- the identified set ----------------------------------------------------------------------------

def _swap_parameters(data):
    p = data["parameters"]
    p[0], p[1] = p[1], p[0]


def _drop_identified(data):
    data["identified"].pop(list(data["identified"])[-1])


def _duplicate_parameter(data):
    data["parameters"].insert(3, data["parameters"][0])


def _swap_covariance_names(data):
    p = data["predicted_accuracy"]["parameters"]
    p[0], p[1] = p[1], p[0]


def _duplicate_covariance_name(data):
    p = data["predicted_accuracy"]["parameters"]
    p[1] = p[0]


def _fixed_identified(data):
    fixed = next(iter(data["fixed"]))
    unit = build_catalog(load_config(PAPER_CONFIG)).entry(fixed).unit
    data["identified"][fixed] = {"value": 0.001, "std": 0.001, "unit": unit}


@pytest.mark.parametrize("change, pattern", [
    (_swap_parameters, r"predicted_accuracy\.parameters: \w+ is in place 1, where the record's parameters less those "
                       r"under fixed have \w+: the order differs"),
    (_drop_identified, r"identified: \w+ is missing \(1 of the \d+ names"),
    (_duplicate_parameter, r"parameters\[3\]: '\w+' is listed twice"),
    (_swap_covariance_names, r"predicted_accuracy\.parameters: \w+ is in place 1, where the record's parameters"),
    (_duplicate_covariance_name, r"predicted_accuracy\.parameters\[1\]: '\w+' is listed twice"),
    (_fixed_identified, r"identified\.\w+: not in the record's parameters less those under fixed"),
], ids=["parameters_reordered", "identified_missing", "parameters_duplicated", "covariance_names_reordered",
        "covariance_names_duplicated", "a_fixed_error_identified"])
def test_parameters_reordered_duplicated_missing_or_extra_are_refused(written, tmp_path, change, pattern):
    _refused(_tampered(tmp_path, written["plain"], change), pattern)


def test_a_file_cut_inside_identified_is_refused(written, tmp_path):
    text = written["plain"].read_text()
    lines = text.splitlines(keepends=True)
    start = next(k for k, line in enumerate(lines) if line.startswith("identified:"))
    for cut in (start + 1, start + 9, start + 41, start + 42):  # after an entry's name, unit, value
        path = tmp_path / f"cut{cut}.yaml"
        path.write_text("".join(lines[:cut]))
        with pytest.raises(InputError, match=r"cut\d+\.yaml: identified(\.\w+(\.(std|unit))?)?: "):
            load_model(path)


# ---- values and sigma ------------------------------------------------------------------------------

def test_a_value_beyond_the_bounds_the_fit_was_solved_within_is_refused(written, tmp_path):
    """Raising the config's bound_multiple does not make room for a value that the fit, bounded at
    50 tolerances (its record's solver.bound_multiple), cannot have given."""
    data = _read(written["plain"])
    cat = build_catalog(load_model(written["plain"]).config)
    name = next(iter(data["identified"]))
    assert data["solver"]["bound_multiple"] == 50.0

    def change(d):
        d["identified"][name]["value"] = 3 * 50.0 * cat.identification_scale(name)
        d["config"].setdefault("identification", {})["bound_multiple"] = 1000.0

    _refused(_tampered(tmp_path, written["plain"], change),
             r"solver\.bound_multiple: 50, but the model's config says 1000 \(config\.identification\.bound_multiple\)")


@pytest.mark.parametrize("text", ["-0.5", ".nan", ".inf", "-.inf", "1e400"])
def test_a_sigma_that_is_not_finite_and_non_negative_is_refused(written, tmp_path, text):
    data = _read(written["plain"])
    name = next(iter(data["identified"]))
    data["identified"][name]["std"] = "SENTINEL"
    path = tmp_path / "m.yaml"
    path.write_text(yaml.dump(data, Dumper=yaml.CSafeDumper, sort_keys=False).replace("SENTINEL", text))
    _refused(path, rf"m\.yaml: identified\.{name}\.std: expected a standard deviation \(finite, 0 or more\), got ")


# ---- stations --------------------------------------------------------------------------------------

def _moved_station(data):
    data["stations"]["B"]["translation_mm"][0] += 5.0


def _no_base(data):
    del data["base_station"]


def _no_fit_and_moved(data):
    del data["station_fit"]
    _moved_station(data)


def _extra_station(data):
    data["stations"]["C"] = data["stations"]["B"]


@pytest.mark.parametrize("change, pattern", [
    (_moved_station, r"stations\.B: not the registration the calibration estimated for that station"),
    (_no_base, r"base_station: missing \(the model has other stations, B"),
    (_extra_station, r"stations\.C: no registration entries of this station in the record's parameters"),
    (_no_fit_and_moved, r"station_fit: missing \(calibrate writes it beside stations"),
], ids=["registration_moved", "base_station_missing", "station_added", "station_fit_removed"])
def test_tampered_stations_are_refused(written, tmp_path, change, pattern):
    _refused(_tampered(tmp_path, written["stations"], change), pattern)
