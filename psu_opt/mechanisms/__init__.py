"""The mechanisms psu_opt calibrates, by the config's ``mechanism:`` key, and the config-level
entry points that reach a machine through its :class:`~psu_opt.mechanisms.interface.Mechanism`.

Nothing outside a mechanism's own package imports that package: the rest of psu_opt asks this
registry (the architecture test checks it).
"""

from __future__ import annotations

import importlib
from collections.abc import MutableMapping

import numpy as np

from psu_opt.catalog import Catalog
from psu_opt.exceptions import InputError
from psu_opt.mechanisms.interface import Mechanism


class _Registry(MutableMapping):
    """Every mechanism by its config key, each built-in package imported when it is first asked
    for: a command on one machine does not load the other's (the hexapod's package took about 30 ms
    of a 3-PSU&S calibrate's start). Another mechanism is registered by setting its entry."""

    def __init__(self, where: dict[str, tuple[str, str]]):
        #: name -> (module, attribute) of a built-in mechanism not yet imported, or the mechanism.
        self._entries: dict[str, Mechanism | tuple[str, str]] = dict(where)

    def __getitem__(self, name: str) -> Mechanism:
        entry = self._entries[name]
        if isinstance(entry, tuple):
            entry = self._entries[name] = getattr(importlib.import_module(entry[0]), entry[1])
        return entry

    def __setitem__(self, name: str, mech: Mechanism) -> None:
        self._entries[name] = mech

    def __delitem__(self, name: str) -> None:
        del self._entries[name]

    def __iter__(self):
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)


#: Every mechanism, by its config key.
MECHANISMS: MutableMapping[str, Mechanism] = _Registry({
    "psu_s": ("psu_opt.mechanisms.psu_s", "PSU_S"),
    "gough_stewart": ("psu_opt.mechanisms.gough_stewart", "GOUGH_STEWART")})
#: The mechanism of a config without a ``mechanism:`` key: the paper's 3-PSU&S.
DEFAULT_MECHANISM = "psu_s"


def mechanism(name: str, where: str = "mechanism") -> Mechanism:
    """The registered mechanism called ``name``; an unknown name is an :class:`InputError` at ``where``."""
    try:
        return MECHANISMS[name]
    except (KeyError, TypeError):
        raise InputError(f"{where}: unknown mechanism {name!r} (known: {', '.join(MECHANISMS)})") from None


def mechanism_of(config) -> Mechanism:
    """The mechanism of a :class:`~psu_opt.setup_records.Config`."""
    return MECHANISMS[config.mechanism]


def build_catalog(config) -> Catalog:
    """The catalog of a config: its mechanism's entries, its targets and its tolerance overrides."""
    return Catalog(mechanism_of(config).catalog, config.tracker.target_names, config.tolerance_overrides())


def nominal_kinematics(config):
    """The config's nominal kinematics, forward solves seeded over its workspace (cached)."""
    return mechanism_of(config).kinematics(config.geometry, config.workspace)


def exact_chain(config):
    """The config's exact erroneous chain (cached)."""
    return mechanism_of(config).chain(config)


def sample_poses(config, n: int, rng: np.random.Generator, margin_deg: float = 0.0, workspace=None) -> np.ndarray:
    """(n, k) poses uniform over the config's workspace (or ``workspace``), internal units, from ``rng``."""
    return mechanism_of(config).sample_poses(config.workspace if workspace is None else workspace, n, rng, margin_deg)


__all__ = ["DEFAULT_MECHANISM", "MECHANISMS", "Mechanism", "build_catalog", "exact_chain", "mechanism",
           "mechanism_of", "nominal_kinematics", "sample_poses"]
