"""Config validation: every listed mistake is a one-line error naming file and key path."""

import copy

import pytest

from psu_opt.config import config_from_dict, config_to_dict, load_config
from psu_opt.exceptions import InputError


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
