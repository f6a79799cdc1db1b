"""The export's largest deviation from the full model is searched on the workspace box's boundary
as well as over the interior sample, and says where it lies (issue 27, finding 7)."""

import json

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.config import load_config
from psu_opt.export import MODEL_OPS, build_export
from psu_opt.identification.problem import identification_scales
from psu_opt.manipulator import ManipulatorModel
from psu_opt.mechanisms import build_catalog
from psu_opt.mechanisms.psu_s.export import max_deviation_deg, reference_commands
from psu_opt.rotation import numeric
from tests.conftest import PAPER_CONFIG, ROOT


def deviation_deg(model, export, angles_deg):
    """The full model's orientation error (deg) commanded by ``export`` at (N, 3) target angles
    (deg), written here from the export's reference implementation alone."""
    R = model.kinematics.rotations(np.radians(angles_deg))
    assert model.kinematics.reachable(R).all()
    reached = MODEL_OPS.predict_rotations(model, reference_commands(export, R))
    return np.degrees(numeric.geodesic_angle(R, reached))


def dense_boundary(ws, psi_step=4.0, step=1.5):
    """(M, 3) angles (deg) on every face of the 3-PSU&S's workspace box: theta and phi at their
    bounds over a fine grid of the other two (psi a full turn, so it has no face); theta = 0 is the
    circle of rotations Rz(psi + phi), one row of phi is all of it."""
    psi = np.arange(ws.psi_deg[0], ws.psi_deg[1], psi_step)
    theta = np.linspace(*ws.theta_deg, int(round((ws.theta_deg[1] - ws.theta_deg[0]) / step)) + 1)
    phi = np.linspace(*ws.phi_deg, int(round((ws.phi_deg[1] - ws.phi_deg[0]) / step)) + 1)
    faces = []
    for t in ws.theta_deg[1:]:
        P, F = np.meshgrid(psi, phi, indexing="ij")
        faces.append(np.stack([P.ravel(), np.full(P.size, t), F.ravel()], axis=1))
    for f in ws.phi_deg:
        P, T = np.meshgrid(psi, theta, indexing="ij")
        faces.append(np.stack([P.ravel(), T.ravel(), np.full(P.size, f)], axis=1))
    circle = np.arange(0.0, 360.0, psi_step)
    faces.append(np.stack([circle, np.zeros_like(circle), np.full(circle.size, ws.phi_deg[0])], axis=1))
    return np.concatenate(faces)


@pytest.fixture(scope="module")
def offset_axes(cfg):
    """A model with errors the effective geometry cannot represent: the paper-18 types (offset
    joint axes dx23, dx34, dx56 among them) at up to 2 identification scales, seeded."""
    cat = build_catalog(cfg)
    names = cat.subset("paper-18-types")
    s = 2 * identification_scales(cat, names) / cat.scales(names)
    model = ManipulatorModel(cfg, tuple(zip(names, (s * np.random.default_rng(3).uniform(-1, 1, len(names))).tolist())))
    return model, build_export(model)


def test_the_export_is_not_beaten_by_a_dense_boundary_search(cfg, offset_axes):
    model, export = offset_axes
    doc = export.document
    stated = doc["max_deviation_deg"]
    interior = max_deviation_deg(model, doc, MODEL_OPS)  # the seeded interior sample alone
    dense = deviation_deg(model, doc, dense_boundary(cfg.workspace))
    print(f"export {stated:.6g} deg, interior sample {interior:.6g} deg, dense boundary grid {dense.max():.6g} deg "
          f"({len(dense)} poses): export / interior {stated / interior:.4f}, export / dense {stated / dense.max():.4f}")
    assert stated > 1e-3  # the form cannot carry these errors: the deviation is real, not round-off
    assert stated >= dense.max() * (1 - 5e-3)
    assert stated >= interior
    # The maximum lies where the document says it does, inside the workspace.
    at = doc["max_deviation_deg_at"]
    assert list(at) == ["psi_deg", "theta_deg", "phi_deg"]
    pose = np.array([list(at.values())])
    assert not cfg.workspace.outside(np.radians(pose)).any()
    np.testing.assert_allclose(deviation_deg(model, doc, pose), stated, rtol=1e-9)
    assert doc["max_deviation_sample"].startswith("a sampled maximum, not a bound: the largest over 4000 seeded")
    assert "boundary faces, edges and corners" in doc["max_deviation_sample"]
    assert export.deviation_at == {"deg": at}


def test_the_grid_form_states_where_its_maximum_lies(cfg, offset_axes):
    """On a smaller workspace (fewer grid nodes to command), the same errors."""
    import dataclasses

    from psu_opt.mechanisms.psu_s.export import grid_commands

    small = dataclasses.replace(cfg, workspace=dataclasses.replace(cfg.workspace, theta_deg=(0.0, 12.0),
                                                                   phi_deg=(-30.0, -15.0)))
    model = ManipulatorModel(small, offset_axes[0].errors)
    grid = build_export(model, grid=True).document
    at = grid["max_deviation_deg_at"]
    pose = np.radians([list(at.values())])
    R = model.kinematics.rotations(pose)
    d = grid_commands(grid, np.degrees(pose), model.kinematics.inverse(R))
    err = float(np.degrees(numeric.geodesic_angle(R, MODEL_OPS.predict_rotations(model, d)))[0])
    np.testing.assert_allclose(err, grid["max_deviation_deg"], rtol=1e-9)
    assert not small.workspace.outside(pose).any() and "interpolation included" in grid["max_deviation_sample"]
    assert grid["max_deviation_deg"] > 1e-6


def test_the_printed_line_calls_it_a_sampled_maximum_and_says_where(tmp_path, capsys):
    assert main(["export", str(PAPER_CONFIG), "--out", str(tmp_path / "n.yaml"), "--format", "yaml"]) == 0
    out = capsys.readouterr().out
    doc = yaml.safe_load((tmp_path / "n.yaml").read_text())
    assert doc["schema"] == "psu_opt.export/1" and len(doc["limbs"]) == 3
    assert doc["max_deviation_deg"] < 1e-9  # the nominal machine: Eq. (3) exactly
    assert "not polished: the sampled deviations are round-off" in doc["max_deviation_sample"]
    assert "(sampled over 4000 workspace poses) and the workspace box's boundary" in out
    assert "a sampled maximum, not a bound, at psi_deg " in out


def test_the_hexapod_export_is_still_round_off_and_says_where(tmp_path, capsys):
    hexcfg = load_config(ROOT / "configs" / "hexapod.yaml")
    cat = build_catalog(hexcfg)
    names = [n for n in cat.names if not n.startswith("reg_")]
    values = np.random.default_rng(13).normal(size=len(names)) * np.array([cat.identification_scale(n) for n in names])
    model = ManipulatorModel(hexcfg, errors=tuple(zip(names, values.tolist())))
    export = build_export(model)
    doc = export.document
    assert doc["max_deviation_mm"] < 1e-9 and doc["max_deviation_deg"] < 1e-9
    columns = ["px_mm", "py_mm", "pz_mm", "rx_deg", "ry_deg", "rz_deg"]
    assert list(doc["max_deviation_mm_at"]) == columns and list(doc["max_deviation_deg_at"]) == columns
    assert doc["max_deviation_sample"].count("not polished: the sampled deviations are round-off") == 2
    assert set(export.deviation_at) == {"deg", "mm"}
    path = tmp_path / "m.yaml"
    model.save(path)
    assert main(["export", str(path), "--out", str(tmp_path / "e.json")]) == 0
    out = capsys.readouterr().out
    assert "mm (sampled over 1000 workspace poses)" in out and "deg at px_mm " in out and "; mm at px_mm " in out
