"""The controller export: what a controller runs in place of the full model (docs/interfaces.md).

Each mechanism states its own export form (for the 3-PSU&S the effective geometry of a generalised
Eq. (3), :mod:`psu_opt.mechanisms.psu_s.export`); this module asks the model's mechanism for it and
writes it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from psu_opt.compensation import commands, predict_rotations
from psu_opt.io import dump_yaml
from psu_opt.mechanisms import mechanism_of
from psu_opt.mechanisms.interface import ModelOps
from psu_opt.manipulator import ManipulatorModel

#: What a mechanism's export needs of a calibrated model: its commands and where they take it.
MODEL_OPS = ModelOps(commands=commands, predict_rotations=predict_rotations)


def export_text(export: dict, fmt: str) -> str:
    if fmt == "json":
        return json.dumps(export, indent=2) + "\n"
    return dump_yaml(export)



@dataclass(frozen=True)
class Export:
    """An export and what is said of it: ``document`` (the file's content, schema
    ``psu_opt.export/1`` or, with ``grid``, ``psu_opt.grid/1``), its sampled ``max_deviation_deg``
    from the full model and ``sample_poses``, the number of seeded workspace poses in the interior
    sample that maximum is searched over, besides a grid on the workspace's boundary and local
    polishes (the document's ``max_deviation_sample`` says how; :mod:`psu_opt.sampled_maximum`)."""

    document: dict
    grid: bool
    max_deviation_deg: float
    sample_poses: int

    @property
    def deviation_at(self) -> dict[str, dict[str, float]]:
        """Where each stated maximum lies, by unit (``deg``, and ``mm`` where the document has it):
        the pose in the mechanism's pose columns."""
        return {unit: self.document[f"max_deviation_{unit}_at"] for unit in ("deg", "mm")
                if f"max_deviation_{unit}_at" in self.document}

    @property
    def schema(self) -> str:
        return self.document["schema"]

    def text(self, fmt: str) -> str:
        """The file: ``json`` or ``yaml``."""
        return export_text(self.document, fmt)


def build_export(model: ManipulatorModel, grid: bool = False, progress=None) -> Export:
    """The export of ``model`` in its mechanism's form: for the 3-PSU&S the effective geometry or,
    with ``grid``, the grid of command corrections. ``progress(step)``, when given, is called with
    each step's name as it is done (the mechanism's: its fit, then the deviation search's interior
    sample, boundary grid and each polish); how many steps depends on the model."""
    document, sampled = mechanism_of(model.config).export(model, grid, MODEL_OPS, progress)
    return Export(document, grid, float(document["max_deviation_deg"]), sampled)
