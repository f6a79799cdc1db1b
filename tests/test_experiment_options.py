"""Experiment options: one frozen record per kind, read once from the experiment file (issue 25 item 7)."""

from __future__ import annotations

import dataclasses
import re

import pytest
import yaml

from psu_opt.cli import main
from psu_opt.exceptions import InputError
from psu_opt.experiments.options import describe, options_dict, read_options
from psu_opt.experiments.runner import _kinds, load_experiment
from tests.conftest import ROOT, assert_one_line as _one_line

PAPER_CONFIG = ROOT / "configs" / "paper_3psu_s.yaml"

#: The example ``DEFAULTS`` dicts the experiments declared before the records (SIM_DEFAULTS and
#: PAPER_DEFAULTS for compensation), as the runner resolved them: the records' defaults must be these.
OLD_DEFAULTS = {
    "pose_planning": {"errors": "table5_errors.yaml", "parameters": "paper-26", "poses": "auto", "reference_poses": 54,
                      "candidates": 200, "criteria": ["D", "A", "E", "K"], "grid": True, "noise_mm": 0.015,
                      "random_designs": 10, "validation_poses": 200, "registration_estimate": "fixed"},
    "linear_vs_nonlinear": {"errors_drawn": "paper-26", "parameters": "paper-26", "error_scale": [0.1, 1.0, 5.0, 20.0],
                            "home_offset_mm": [0.0, 3.0], "noise_mm": [0.002, 0.015, 0.05], "poses": [20, 54, 200],
                            "repetitions": 2, "methods": ["linear", "iterated", "nonlinear", "map"],
                            "validation_poses": 100, "linear_factor": 1.5, "headline_poses": 54},
    "study": {"parts": ["verify_error_model.yaml", "sensitivity.yaml", "simulate_calibration.yaml",
                        "compensation.yaml", "paper_table6.yaml", "pose_planning_main.yaml"]},
    "compensation": {"poses": 54, "noise_mm": 0.015, "error_set": "paper-18-types", "error_scale": 3.0,
                     "parameters": "full", "method": "nonlinear", "validation_poses": 200, "table_poses": 12},
    "paper_data": {"data": "paper_table6.csv", "compare": [], "nested": False},
    "simulate_calibration": {"errors": "table5_errors.yaml", "parameters": "paper-26", "poses": 54, "noise_mm": 0.002,
                             "target_sets": [["T1"], ["T1", "T2", "T3"]],
                             "methods": ["linear", "iterated", "nonlinear"], "repetitions": 20,
                             "validation_poses": 200, "registration_estimate": "fixed", "prior": "none"},
    "workspace": {"grid": {"psi": 36, "theta": 16, "phi": 4}, "random_poses": 5000, "margin_deg": 10.0},
    "verify_error_model": {"poses_deg": [[35.0, 15.0, 60.0], [45.0, 20.0, -30.0], [55.0, 20.0, -45.0]],
                           "pose_names": ["I", "II'", "III'"],
                           "paper_poses_deg": [[35.0, 15.0, 60.0], [45.0, 20.0, 120.0], [55.0, 20.0, 240.0]],
                           "limb": 1, "scales": [0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0]},
    "sensitivity": {"workspace_sample": {"mode": "random", "count": 1000}, "draws": 1000, "limbs": [1],
                    "threshold": 0.1, "joint": {"poses": 4000, "exact_subsample": 300}},
}
#: The runner's old ``LIMITS`` table: the stated range of each limited option, by kind.
OLD_LIMITS = {
    "verify_error_model": {"limb": (1, 3), "scales": (1e-6, 100.0), "poses_deg": (0.0, 60.0)},
    "sensitivity": {"draws": (1, 1e6), "threshold": (0.0, 1.0), "workspace_sample.count": (1, 1e6),
                    "joint.poses": (1, 1e6), "joint.exact_subsample": (1, 1e5), "limbs": (1, 3)},
    "workspace": {"grid.psi": (2, 400), "grid.theta": (2, 400), "grid.phi": (2, 400), "random_poses": (1, 1e6),
                  "margin_deg": (0.0, 30.0)},
    "simulate_calibration": {"poses": (1, 1e4), "noise_mm": (0.0, 10.0), "repetitions": (0, 1e4),
                             "validation_poses": (1, 1e5)},
    "compensation": {"poses": (1, 1e4), "noise_mm": (0.0, 10.0), "error_scale": (0.0, 100.0),
                     "validation_poses": (1, 1e5), "table_poses": (0, 1e4)},
    "linear_vs_nonlinear": {"error_scale": (0.0, 100.0), "home_offset_mm": (0.0, 50.0), "noise_mm": (1e-6, 10.0),
                            "poses": (1, 1e4), "repetitions": (1, 1e4), "validation_poses": (1, 1e5),
                            "linear_factor": (1.0, 1e3), "headline_poses": (1, 1e4)},
    "pose_planning": {"poses": (1, 1e4), "reference_poses": (1, 1e4), "candidates": (1, 1e5),
                      "noise_mm": (1e-6, 10.0), "random_designs": (1, 1e4), "validation_poses": (1, 1e5)},
    "study": {}, "paper_data": {},
}


def record_type(kind: str) -> type:
    return _kinds()[kind][0]


@pytest.mark.parametrize("kind", sorted(OLD_DEFAULTS))
def test_each_records_defaults_are_the_old_defaults_dict(kind):
    got = options_dict(record_type(kind)())
    assert got == OLD_DEFAULTS[kind]
    assert list(got) == list(OLD_DEFAULTS[kind])  # the resolved experiment keeps its key order
    assert repr(got) == repr(OLD_DEFAULTS[kind])  # and its number types (54, not 54.0)


def test_the_runner_maps_every_kind_to_a_frozen_record_and_a_run_function():
    assert set(_kinds()) == set(OLD_DEFAULTS)
    for kind, (cls, run) in _kinds().items():
        assert dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen, kind
        assert callable(run), kind


def _limited(cls: type, prefix: str = "") -> dict[str, tuple[float, float]]:
    out = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if dataclasses.is_dataclass(default):
            out.update(_limited(type(default), f"{prefix}{f.name}."))
        elif "range" in f.metadata:
            out[prefix + f.name] = tuple(f.metadata["range"])
    return out


@pytest.mark.parametrize("kind", sorted(OLD_LIMITS))
def test_each_record_states_the_old_ranges_and_documents_every_option(kind):
    cls = record_type(kind)
    assert _limited(cls) == OLD_LIMITS[kind]
    for name, _, _, doc in describe(cls):
        assert doc, f"{kind}: options.{name} has no description"


@pytest.mark.parametrize("kind", sorted(OLD_DEFAULTS))
def test_records_are_frozen_and_hold_no_mutable_lists(kind):
    rec = read_options("e.yaml", record_type(kind), None)
    name = dataclasses.fields(rec)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(rec, name, 1)

    def walk(x):
        assert not isinstance(x, (list, dict, set)), (kind, x)
        if dataclasses.is_dataclass(x):
            with pytest.raises(dataclasses.FrozenInstanceError):
                setattr(x, dataclasses.fields(x)[0].name, 1)
            for f in dataclasses.fields(x):
                walk(getattr(x, f.name))
        elif isinstance(x, tuple):
            for v in x:
                walk(v)

    walk(rec)
    # The plain form reads back into the same record.
    assert read_options("e.yaml", record_type(kind), options_dict(rec)) == rec


def test_numbers_take_the_fields_type_and_list_elements_stay_as_written():
    from psu_opt.experiments.linear_nonlinear import LinearNonlinearOptions
    from psu_opt.experiments.workspace import WorkspaceOptions

    ws = read_options("e.yaml", WorkspaceOptions, {"margin_deg": 5, "random_poses": 300.0, "grid": {"psi": 10}})
    assert ws.margin_deg == 5.0 and isinstance(ws.margin_deg, float)
    assert ws.random_poses == 300 and isinstance(ws.random_poses, int)
    assert (ws.grid.psi, ws.grid.theta, ws.grid.phi) == (10, 16, 4)
    # A sweep's values are trial coordinates (their seeds hash them as written): 1 stays 1, not 1.0.
    lvn = read_options("e.yaml", LinearNonlinearOptions, {"error_scale": [1, 2.5]})
    assert lvn.error_scale == (1, 2.5) and type(lvn.error_scale[0]) is int
    assert options_dict(lvn)["error_scale"] == [1, 2.5]


def _run(tmp_path, capsys, kind: str, options) -> str:
    exp = tmp_path / "e.yaml"
    exp.write_text(yaml.safe_dump({"kind": kind, "config": str(PAPER_CONFIG), "options": options}))
    out = tmp_path / "out"
    assert main(["run", str(exp), "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert not out.exists()
    return err.strip()


@pytest.mark.parametrize("kind,options,message", [
    # unknown keys, at the top and in a nested record
    ("workspace", {"grid_size": 3}, "options.grid_size: unknown option (allowed: grid, margin_deg, random_poses)"),
    ("sensitivity", {"joint": {"exact": 1}}, "options.joint.exact: unknown option (allowed: exact_subsample, poses)"),
    ("compensation", {"extra": 1}, "options.extra: unknown option (allowed: error_scale, error_set, method, noise_mm, "
                                   "parameters, poses, table_poses, validation_poses)"),
    # wrong types
    ("workspace", {"random_poses": "many"}, "options.random_poses: expected int like 5000, got 'many'"),
    ("workspace", {"random_poses": 3.5}, "options.random_poses: expected int like 5000, got 3.5"),
    ("compensation", {"noise_mm": "a"}, "options.noise_mm: expected float like 0.015, got 'a'"),
    ("paper_data", {"nested": 1}, "options.nested: expected bool like False, got 1"),
    ("sensitivity", {"joint": []}, "options.joint: expected a mapping, got list"),
    ("simulate_calibration", {"target_sets": [[1]]},
     "options.target_sets: expected list like [['T1'], ['T1', 'T2', 'T3']], got [[1]]"),
    ("pose_planning", {"criteria": "D"}, "options.criteria: expected list like ['D', 'A', 'E', 'K'], got 'D'"),
    # out of range
    ("workspace", {"margin_deg": -100}, "options.margin_deg: expected numbers in [0, 30], got -100.0"),
    ("workspace", {"grid": {"psi": 100000}}, "options.grid.psi: expected numbers in [2, 400], got 100000"),
    ("compensation", {"error_scale": 1000}, "options.error_scale: expected numbers in [0, 100], got 1000.0"),
    ("linear_vs_nonlinear", {"noise_mm": [0.01, 0]}, "options.noise_mm: expected numbers in [1e-06, 10], got 0"),
    ("linear_vs_nonlinear", {"error_scale": []}, "options.error_scale: expected a non-empty list"),
    ("verify_error_model", {"poses_deg": [[0, 80, 0]]},
     "options.poses_deg (theta): expected numbers in [0, 60], got 80"),
    ("pose_planning", {"poses": [16, 0]}, "options.poses: expected numbers in [1, 10000], got 0"),
    # nested lists and the records' own checks
    ("paper_data", {"compare": ["frame_a"]}, "options.compare: each entry must be a list of catalog names"),
    ("paper_data", {"compare": [[]]}, "options.compare: each entry must be a list of catalog names"),
    ("paper_data", {"nested": True}, "options.nested: needs the parameter sets to choose from in options.compare"),
    ("study", {"parts": []}, "options.parts: expected a non-empty list of experiment files"),
    ("study", {"parts": [1]}, "options.parts: expected list like ['verify_error_model.yaml', 'sensitivity.yaml', "
                              "'simulate_ca..., got [1]"),
    ("linear_vs_nonlinear", {"methods": ["linear", "x"]},
     "options.methods: 'x' is not one of linear, iterated, nonlinear, map"),
    ("linear_vs_nonlinear", {"headline_poses": 30}, "options.headline_poses: 30 is not among options.poses"),
    ("simulate_calibration", {"prior": "maybe"}, "options.prior: expected one of "),
    ("simulate_calibration", {"methods": ["linear", "gradient"]},
     "options.methods: expected a list among linear, iterated, nonlinear"),
    ("pose_planning", {"registration_estimate": "x"}, "options.registration_estimate: expected one of "),
    ("pose_planning", {"poses": 2.5}, 'options.poses: expected "auto", a positive integer or a list of them, got 2.5'),
    ("sensitivity", {"workspace_sample": {"mode": "cube"}},
     "options.workspace_sample.mode: expected 'random' or 'grid', got 'cube'"),
])
def test_a_bad_option_is_one_line_naming_the_file_the_key_and_what_was_expected(tmp_path, capsys, kind, options,
                                                                                  message):
    err = _run(tmp_path, capsys, kind, options)
    assert err.startswith(f"psu-opt: error: {tmp_path / 'e.yaml'}: {message}"), err


def test_a_mistake_is_refused_when_the_file_is_read_before_any_work(tmp_path):
    """The records' checks run in load_experiment: a file with a bad option never starts."""
    exp = tmp_path / "e.yaml"
    exp.write_text(yaml.safe_dump({"kind": "linear_vs_nonlinear", "config": str(PAPER_CONFIG),
                                   "options": {"methods": ["iterated", "map"]}}))
    with pytest.raises(InputError, match=re.escape("options.methods: the comparison needs linear and at least one "
                                                   "other method")):
        load_experiment(exp)


@pytest.mark.parametrize("spec,match", [
    ({"kind": ["x"]}, r"kind: unknown experiment kind"),
    ({"kind": "verify_error_model", "options": {"poses_deg": [["a", "b", "c"]]}}, r"options\.poses_deg: expected list"),
    ({"kind": "verify_error_model", "options": {"scales": []}}, r"options\.scales: expected a non-empty list"),
    ({"kind": "verify_error_model", "options": {"scales": [-1]}}, r"options\.scales: expected numbers in"),
    ({"kind": "verify_error_model", "options": {"limb": 7}}, r"options\.limb: expected numbers in \[1, 3\]"),
    ({"kind": "verify_error_model", "options": {"poses_deg": [[0, 80, 0]]}}, r"options\.poses_deg \(theta\)"),
    ({"kind": "sensitivity", "options": {"draws": 0}}, r"options\.draws: expected numbers in"),
    ({"kind": "sensitivity", "options": {"threshold": -1}}, r"options\.threshold: expected numbers in \[0, 1\]"),
    ({"kind": "workspace", "options": {"margin_deg": -100}}, r"options\.margin_deg"),
    ({"kind": "workspace", "options": {"grid": {"psi": 100000, "theta": 4, "phi": 2}}}, r"options\.grid\.psi"),
    ({"kind": "workspace", "options": {"random_poses": 0}}, r"options\.random_poses"),
])
def test_experiment_options_are_checked_for_type_and_range(tmp_path, capsys, spec, match):
    exp = tmp_path / "e.yaml"
    exp.write_text(yaml.safe_dump({"config": str(PAPER_CONFIG), **spec}))
    _one_line(capsys, main(["run", str(exp), "--out", str(tmp_path / "out"), "-q"]), rf"e\.yaml: {match}")
    assert not (tmp_path / "out").exists()
