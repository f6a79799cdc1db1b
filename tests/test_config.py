"""Config validation: every listed mistake is a one-line error naming file and key path."""

import copy

import pytest

from psu_opt.cli import main
from psu_opt.config import config_from_dict, config_to_dict, load_config
from psu_opt.exceptions import InputError
from tests.conftest import (ERRORS, PAPER_CONFIG, POSES, TARGETS, assert_one_line as _one_line,
                            paper_config_file as _config)


def test_paper_config_carries_table3(cfg):
    g = cfg.geometry
    assert (g.a_mm, g.b_mm, g.l_mm, g.h_mm, g.h0_mm) == (160.0, 216.0, 280.0, 567.0, 75.0)
    assert cfg.workspace.phi_deg == (-60.0, -15.0) and cfg.workspace.theta_deg == (0.0, 30.0)
    assert len(cfg.tracker.target_names) == 3


def test_round_trip_dict(cfg):
    assert config_from_dict(config_to_dict(cfg)) == cfg


def _mutated(d, path, value=None, delete=False):
    d = copy.deepcopy(d)
    node = d
    for k in path[:-1]:
        node = node[k]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


@pytest.mark.parametrize("path,value,delete,match", [
    (("geometry", "a_mmm"), 1.0, False, r"cfg\.yaml: geometry\.a_mmm: unknown key"),
    (("extra",), 1, False, r"cfg\.yaml: extra: unknown key"),
    (("geometry", "l_mm"), "long", False, r"geometry\.l_mm: expected a number, got str"),
    (("geometry", "h_mm"), -5.0, False, r"geometry\.h_mm: expected a positive length"),
    (("geometry", "b_mm"), 0, False, r"geometry\.b_mm: expected a positive length"),
    (("geometry", "h0_mm"), None, True, r"geometry\.h0_mm: required key is missing"),
    (("tracker", "registration", "rotation"), [[1, 0, 0], [0, 1, 0.1], [0, 0, 1]], False,
     r"tracker\.registration\.rotation: not orthonormal"),
    (("tracker", "registration", "rotation"), [[1, 0, 0], [0, 1, 0], [0, 0, -1]], False,
     r"tracker\.registration\.rotation: a reflection"),
    (("tracker", "targets_mm"), {"T1": [0, 0, 0], "T2": [1, 0, 0]}, False,
     r"tracker\.targets_mm: expected at least three targets, got 2"),
    (("tracker", "targets_mm"), {"T1": [0, 0, 0], "T2": [1, 1, 1], "T3": [2, 2, 2]}, False,
     r"tracker\.targets_mm: the targets are collinear"),
    (("tracker", "targets_mm", "T2"), [1.0, 2.0], False, r"tracker\.targets_mm\.T2: expected a list of 3 numbers"),
    (("workspace_deg", "theta"), [30.0, 0.0], False, r"workspace_deg\.theta: expected \[low, high\] with low < high"),
    (("workspace_deg", "phi"), [-15.0, -15.0], False, r"workspace_deg\.phi: expected \[low, high\] with low < high"),
    (("workspace_deg", "psi"), [], False, r"workspace_deg\.psi: expected a list of 2 numbers"),
    (("tracker", "noise_std_mm"), True, False, r"tracker\.noise_std_mm: expected a number, got bool"),
])
def test_validation_errors(config_dict, write_config, path, value, delete, match):
    p = write_config(_mutated(config_dict, path, value, delete))
    with pytest.raises(InputError, match=match) as info:
        load_config(p)
    assert "\n" not in str(info.value)


def test_malformed_yaml(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("geometry: [1, 2\n  a: b")
    with pytest.raises(InputError, match=r"bad\.yaml: malformed YAML at line \d+"):
        load_config(p)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match=r"nope\.yaml: cannot read file"):
        load_config(tmp_path / "nope.yaml")


@pytest.mark.parametrize("where,value,match", [
    (("geometry", "a_mm"), 10 ** 400, r"geometry\.a_mm: expected a finite number, got an integer of 401 digits"),
    (("geometry", "l_mm"), 1e300, r"geometry\.l_mm: expected a value in \[0, 100000\]"),
    (("tracker", "noise_std_mm"), 1e-300, r"tracker\.noise_std_mm: expected a value in"),
])
def test_huge_and_tiny_numbers_are_one_line_naming_the_key(tmp_path, capsys, where, value, match):
    def mutate(doc):
        doc[where[0]][where[1]] = value
    cfg = _config(tmp_path, mutate)
    _one_line(capsys, main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]), match)


def test_a_geometry_that_cannot_assemble_blames_the_geometry(tmp_path, capsys):
    def mutate(doc):
        doc["geometry"]["a_mm"] = 5000.0
    cfg = _config(tmp_path, mutate)
    for argv in (["simulate", str(cfg), str(POSES), "--errors", str(ERRORS), "--out", str(tmp_path / "d.csv")],
                 ["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]):
        _one_line(capsys, main(argv), r"geometry \(a_mm 5000.*cannot assemble at any pose")


def test_a_rank_rtol_out_of_its_range_is_refused(tmp_path, capsys):
    def mutate(doc):
        doc["identification"] = {"rank_rtol": 2}
    cfg = _config(tmp_path, mutate)
    _one_line(capsys, main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]),
              r"identification\.rank_rtol: expected a value in \[1e-16, 0\.1\]")


def test_a_mistake_in_the_config_is_blamed_on_the_config_not_the_data(tmp_path, capsys):
    def mutate(doc):
        doc["identification"] = {"parameters": ["dl_1", "no_such_error"]}
    cfg = _config(tmp_path, mutate)
    data = tmp_path / "d.csv"
    assert main(["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(ERRORS), "--out", str(data)]) == 0
    capsys.readouterr()
    _one_line(capsys, main(["calibrate", str(cfg), str(data), "--out", str(tmp_path / "m.yaml")]),
              r"cfg\.yaml: identification\.parameters: unknown error name 'no_such_error'")
    listed = _config(tmp_path, text="- just\n- a list\n")
    _one_line(capsys, main(["compensate", str(listed), str(TARGETS), "--out", str(tmp_path / "c.csv")]),
              r"cfg\.yaml: neither a calibrated model|cfg\.yaml: expected a mapping")


@pytest.mark.parametrize("phi,ok", [([-60.0, -15.0], True), ([10.0, 50.0], True), ([-30.0, 30.0], False),
                                    ([-60.0, -5.0], False), ([300.0, 345.0], True), ([300.0, 365.0], False)])
def test_a_workspace_at_the_torsion_singularity_is_refused(tmp_path, capsys, phi, ok):
    def mutate(doc):
        doc["workspace_deg"]["phi"] = phi
    cfg = _config(tmp_path, mutate)
    code = main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv"), "--allow-outside-workspace"])
    if ok:
        assert code in (0, 2) and "torsion singularity" not in capsys.readouterr().err
    else:
        _one_line(capsys, code, r"workspace_deg\.phi: .* of the torsion singularity at phi = -?\d+ deg")
