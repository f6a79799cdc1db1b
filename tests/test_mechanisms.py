"""The mechanism seam: the registry, the config's ``mechanism:`` key, and what a mechanism owns."""

from __future__ import annotations

import dataclasses
import inspect
from pathlib import Path

import pytest

from psu_opt import mechanisms
from psu_opt.catalog import CatalogSpec, ErrorEntry
from psu_opt.cli import main
from psu_opt.config import config_from_dict, config_to_dict
from psu_opt.exceptions import InputError
from psu_opt.io import dump_yaml
from psu_opt.mechanisms import MECHANISMS, build_catalog, mechanism, mechanism_of
from psu_opt.mechanisms.interface import Mechanism
from psu_opt.mechanisms.psu_s import PSU_S


def test_the_registry_holds_the_3psus_as_the_default(cfg):
    assert mechanisms.DEFAULT_MECHANISM == "psu_s"
    assert MECHANISMS["psu_s"] is PSU_S
    assert cfg.mechanism == "psu_s"
    assert mechanism_of(cfg) is PSU_S
    assert isinstance(PSU_S, Mechanism)
    # Every abstract method is implemented (else PsuS() would not instantiate), and each is the
    # mechanism's own, not the interface's.
    for name, member in inspect.getmembers(Mechanism, predicate=inspect.isfunction):
        if getattr(member, "__isabstractmethod__", False):
            assert getattr(type(PSU_S), name) is not member, name


def test_mechanism_key_absent_or_psu_s_reads_the_same_and_writes_no_key(cfg):
    data = config_to_dict(cfg)
    assert "mechanism" not in data  # old configs and outputs stay as they were
    named = config_from_dict({"mechanism": "psu_s", **data}, source="named.yaml")
    assert named == cfg
    assert config_to_dict(named) == data


@pytest.mark.parametrize("value", ["gough_stewart_typo", 3, None, ["psu_s"]])
def test_an_unknown_mechanism_is_one_line_naming_the_key_and_the_known_ones(cfg, value):
    data = {"mechanism": value, **config_to_dict(cfg)}
    with pytest.raises(InputError) as exc:
        config_from_dict(data, source="lab.yaml")
    msg = str(exc.value)
    assert msg.startswith("lab.yaml: mechanism: unknown mechanism")
    assert "known: psu_s" in msg and "\n" not in msg
    with pytest.raises(InputError, match=r"^where: unknown mechanism 'x' \(known: psu_s, gough_stewart\)$"):
        mechanism("x", where="where")


def test_the_cli_refuses_an_unknown_mechanism_with_status_2(cfg, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(dump_yaml({"mechanism": "hexapod", **config_to_dict(cfg)}))
    assert main(["errors", "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith(f"{bad}: mechanism: unknown mechanism 'hexapod' (known: psu_s, gough_stewart)")


def test_the_catalog_is_the_mechanisms_entries_then_the_trackers(cfg):
    cat = build_catalog(cfg)
    T = len(cfg.tracker.target_names)
    geometric = [e.name for e in PSU_S.catalog.entries]
    assert len(geometric) == 3 * 24 + 9  # 24 entries per PSU limb, 9 in the S limb
    assert cat.names[:len(geometric)] == geometric
    rest = cat.names[len(geometric):]
    assert rest == ([f"lc_{t}_{ax}" for t in cfg.tracker.target_names for ax in "xyz"]
                    + ["frame_a", "frame_b", "frame_g", "reg_x", "reg_y", "reg_z", "reg_a", "reg_b", "reg_g"])
    assert len(rest) == 3 * T + 3 + 6
    assert cat.subset("paper-26")[-3:] == [f"lc_{cfg.tracker.target_names[0]}_{ax}" for ax in "xyz"]
    assert len(cat.subset("paper-18-types")) == 3 * 12 + 6
    assert cat.spec.types == tuple(dict.fromkeys(cat.entry(n).type_key for n in cat.subset("paper-18-types")))


class _Toy(Mechanism):
    """A second mechanism with sections of its own, to show that the config defers to it."""

    name = "toy"
    title = "toy"
    pose_columns = ("a_deg",)
    actuator_columns = ("q_mm",)
    command_columns = ("a_cmd_deg",)
    measurement_kinds = ("points",)
    catalog = CatalogSpec(entries=(ErrorEntry("dq", "Δq", "mm", 1, "home", "d", -1, "dq", None, None, 0.3),),
                          subsets={}, measured_frame=False)
    default_parameters = "full"

    def gauge(self, config):
        return {"fixed": (), "translation": (), "full": ()}
    setup_keys = (frozenset({"toy_geometry"}), frozenset())

    def read_setup(self, reader, top, target_names):
        g = reader.mapping(top["toy_geometry"], "toy_geometry", {"arm_mm"})
        return {"geometry": reader.number(g["arm_mm"], "toy_geometry.arm_mm", positive=True), "workspace": None,
                "limits": None}

    def setup_to_dict(self, config):
        return {"toy_geometry": {"arm_mm": config.geometry}}

    def sample_poses(self, workspace, n, rng, margin_deg=0.0):
        return rng.uniform(size=(n, 1))

    has_position, pose_symbols, error_names, error_symbols, error_units = False, ("a",), ("da",), ("Δa",), ("deg",)
    coordinate_rules: dict = {}

    def limits_to_dict(self, config):
        return {}

    def _unused(self, *args, **kwargs):
        raise NotImplementedError("not needed to read a config")

    # What reading a config does not reach; each still has to be implemented for the class to exist.
    kinematics = chain = linear_model = platform_origin = within_limits = visible_targets = export = _unused
    poses_to_output = poses_from_output = frames_of = poses_of = coordinate_errors = coordinate_defined = _unused
    pose_view = _unused


def test_a_second_mechanism_reads_its_own_sections_and_its_own_catalog(cfg, monkeypatch):
    monkeypatch.setitem(MECHANISMS, "toy", _Toy())
    data = config_to_dict(cfg)
    toy = {"mechanism": "toy", "toy_geometry": {"arm_mm": 250.0}, "tracker": data["tracker"],
           "tolerances": {"dq": 0.2}}
    c = config_from_dict(toy, source="toy.yaml")
    assert (c.mechanism, c.geometry) == ("toy", 250.0)
    assert config_to_dict(c) == toy
    assert build_catalog(c).names == ["dq"] + [f"lc_{t}_{ax}" for t in cfg.tracker.target_names for ax in "xyz"] + [
        f"reg_{ax}" for ax in "xyzabg"]
    # The 3-PSU&S's sections are not the toy's, and its catalog names are unknown to it.
    with pytest.raises(InputError, match=r"^toy.yaml: geometry: unknown key"):
        config_from_dict({**toy, "geometry": data["geometry"]}, source="toy.yaml")
    with pytest.raises(InputError, match=r"^toy.yaml: tolerances.dl_1: unknown error name"):
        config_from_dict({**toy, "tolerances": {"dl_1": 0.1}}, source="toy.yaml")
    with pytest.raises(InputError, match=r"^toy.yaml: toy_geometry.arm_mm: expected a positive"):
        config_from_dict({**toy, "toy_geometry": {"arm_mm": -1}}, source="toy.yaml")
    assert dataclasses.replace(c, mechanism="psu_s").mechanism == "psu_s"


def test_the_cli_choices_are_the_librarys_constants():
    """Item 6: a choice offered on the command line is the library's own constant, so the two
    cannot drift apart (and the criteria's meanings cover exactly the criteria)."""
    import argparse

    from psu_opt.cli import build_parser
    from psu_opt.design.criteria import MEANING
    from psu_opt.setup_records import CRITERIA, EXPORT_FORMATS, METHODS, REGISTRATION_ESTIMATES

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    choices = {(cmd, a.dest): tuple(a.choices) for cmd, p in sub.choices.items() for a in p._actions if a.choices}
    assert choices[("plan", "criterion")] == CRITERIA == tuple(MEANING)
    assert choices[("export", "format")] == EXPORT_FORMATS
    assert choices[("calibrate", "method")] == METHODS
    assert choices[("validate", "estimate_registration")] == tuple(e for e in REGISTRATION_ESTIMATES if e != "fixed")


def test_measurement_files_use_the_mechanisms_actuator_columns_and_kinds(cfg, monkeypatch, tmp_path):
    """A measurement CSV is read with the config's mechanism's actuator columns, written back with
    them, and a kind the mechanism does not take is refused in one line."""
    from psu_opt.measurement import read_measurements, write_measurements

    monkeypatch.setitem(MECHANISMS, "toy", _Toy())
    data = config_to_dict(cfg)
    toy = config_from_dict({"mechanism": "toy", "toy_geometry": {"arm_mm": 250.0}, "tracker": data["tracker"]},
                           source="toy.yaml")
    names = toy.tracker.target_names
    points = tmp_path / "points.csv"
    points.write_text("pose,q_mm,target,x_mm,y_mm,z_mm\n" + "".join(
        f"{p},{10.0 * p},{t},{p}.5,2.0,3.0\n" for p in (1, 2) for t in names))
    meas = read_measurements(points, toy)
    assert meas.actuator_columns == ("q_mm",) and meas.d_mm.tolist() == [[10.0], [20.0]]
    out = tmp_path / "again.csv"
    write_measurements(out, meas, names)
    assert out.read_text().splitlines()[0] == "pose,q_mm,target,x_mm,y_mm,z_mm"
    assert read_measurements(out, toy).xyz_mm.tolist() == meas.xyz_mm.tolist()
    frames = tmp_path / "frames.csv"
    frames.write_text("pose,q_mm,psi_deg,theta_deg,phi_deg\n1,10,0,10,-30\n")
    with pytest.raises(InputError, match=rf"^{frames}:1: orientation data are not taken for the toy \(it takes points\)$"):
        read_measurements(frames, toy)
    with pytest.raises(InputError, match=r"give either q_mm..q_mm or a_cmd_deg..a_cmd_deg, not both"):
        both = tmp_path / "both.csv"
        both.write_text("pose,q_mm,a_cmd_deg,target,x_mm,y_mm,z_mm\n1,1,1,T1,0,0,0\n")
        read_measurements(both, toy)


def test_the_registry_loads_a_mechanism_only_when_asked_and_under_its_own_name():
    """A 3-PSU&S command does not import the hexapod's package; every key is its mechanism's name."""
    import subprocess
    import sys

    code = ("import sys; from psu_opt.config import load_config; from psu_opt.mechanisms import exact_chain; "
            "exact_chain(load_config('configs/paper_3psu_s.yaml')); "
            "print('psu_opt.mechanisms.gough_stewart' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "False"
    assert [MECHANISMS[k].name for k in MECHANISMS] == list(MECHANISMS) == ["psu_s", "gough_stewart"]
    with pytest.raises(InputError, match="unknown mechanism"):
        mechanism(["psu_s"])
