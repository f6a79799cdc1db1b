"""What a mechanism tells the framework about itself: the one seam between a machine and the rest.

Measurement, identification, design, compensation, validation, export, the reports and the CLI
reach a machine only through a :class:`Mechanism` (found by the config's ``mechanism:`` key in
:mod:`psu_opt.mechanisms`). A mechanism is a package (``psu_opt/mechanisms/<name>/``) that owns:

- its set-up records and their config sections (``geometry``, the workspace, ``limits``);
- its pose parameterisation: the pose columns, their conversion to and from a rotation (and, for a
  6-DOF machine, a position) and a seeded uniform sample of its workspace;
- its actuator names (the measurement CSV's actuator and commanded-pose columns);
- its nominal kinematics (inverse, forward, reachability, Jacobians) and its exact erroneous chain;
- its part of the error catalog and its named subsets, and the gauge that defines the base frame
  when the registration is estimated;
- its set-up limits (stroke, joints, line of sight).

How to add one: docs/mechanisms.md.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from psu_opt.catalog import CatalogSpec
from psu_opt.reader import Reader


@dataclass(frozen=True, eq=False)
class PoseFrames:
    """Poses with their frames, computed once: ``poses`` (N, k) in internal units (the order of
    :attr:`Mechanism.pose_columns`), the platform rotations ``R`` (N, 3, 3) and the positions ``p``
    (N, 3) mm of its reference point O'.

    The pose-level methods (``forward_poses``, ``joints_from_poses``, ``jc_poses``, ...) pass this
    record, so that each mechanism works from whichever it computed first: the 3-PSU&S's forward
    solution is a rotation (its angles and position follow from it; going back from the angles would
    add round-off), a hexapod's is the pose (its frame follows from it)."""

    poses: np.ndarray
    R: np.ndarray
    p: np.ndarray

    def __len__(self) -> int:
        return len(self.R)

    def subset(self, idx) -> "PoseFrames":
        """The poses at ``idx`` (indices, a slice or a boolean mask)."""
        return PoseFrames(self.poses[idx], self.R[idx], self.p[idx])


def as_pose_frames(poses, frames: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]) -> PoseFrames:
    """``poses`` as a :class:`PoseFrames`: as it is when it is one, else (N, k) pose coordinates whose
    frames ``frames(poses) -> (R, p)`` gives (a mechanism's own)."""
    if isinstance(poses, PoseFrames):
        return poses
    x = np.atleast_2d(np.asarray(poses, dtype=float))
    R, p = frames(x)
    return PoseFrames(x, R, p)


class NominalKinematics(Protocol):
    """A mechanism's nominal kinematics, batched over poses (for the 3-PSU&S
    :class:`psu_opt.mechanisms.psu_s.kinematics.PsuSKinematics`).

    The pose-level methods take (N, k) pose coordinates or a :class:`PoseFrames`; ``forward_poses``
    and ``pose_frames`` give a :class:`PoseFrames`. The R-only methods (``inverse``, ``forward``,
    ``reachable``, ``condition_number``) are each mechanism's own form and serve only where its
    pose follows from its orientation."""

    geometry: Any
    #: Poses whose scaled Jacobian condition number exceeds this are refused as near-singular.
    max_condition: float

    def pose_frames(self, poses) -> PoseFrames: ...
    def forward_poses(self, d_mm: np.ndarray, labels: list[str] | None = None) -> PoseFrames: ...
    def reachable_poses(self, poses) -> np.ndarray: ...
    def condition_number_poses(self, poses) -> np.ndarray: ...

    def rotations(self, poses: np.ndarray) -> np.ndarray: ...
    def inverse(self, R: np.ndarray, labels: list[str] | None = None) -> np.ndarray: ...
    def inverse_poses(self, poses: np.ndarray, labels: list[str] | None = None) -> np.ndarray: ...
    def pose_text(self, pose: np.ndarray) -> str: ...
    def forward(self, d_mm: np.ndarray, labels: list[str] | None = None) -> np.ndarray: ...
    def reachable(self, R: np.ndarray) -> np.ndarray: ...
    def condition_number(self, R: np.ndarray) -> np.ndarray: ...


class ExactChain(Protocol):
    """A mechanism's exact erroneous chain: the closure over its passive joints z for actuator
    values d and the full error vector eps (for the 3-PSU&S :class:`psu_opt.mechanisms.psu_s.chain.PsuSChain`)."""

    #: Catalog length, the number of passive joints the closure solves for, and of actuators.
    n: int
    n_joints: int
    n_actuators: int
    catalog: Any

    def pose(self, d_mm: np.ndarray, eps: np.ndarray, z0: np.ndarray | None = None,
             labels: list[str] | None = None, check: bool = True): ...
    def nominal_joints(self, R: np.ndarray) -> np.ndarray: ...
    def joints_from_poses(self, poses) -> np.ndarray:
        """(N, n_joints) passive joints z of the nominal machine at poses ((N, k) or
        :class:`PoseFrames`): the seeds of the closure."""
    def exact_inverse(self, R_platform: np.ndarray, d0: np.ndarray, z0: np.ndarray,
                      eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class CoordinateRule:
    """Where a pose coordinate's error means something (see :meth:`Mechanism.coordinate_defined`),
    in words: ``caption`` for a table header or plot axis (``θ ≥ 5°``), ``where`` and ``where_text``
    after "over the poses" in plain text and in a report (``with a tilt theta of at least 5 deg``,
    ``with a tilt θ of at least 5°``), and ``why`` (``below it psi is ill-defined``)."""

    caption: str
    where: str
    where_text: str
    why: str


@dataclass(frozen=True)
class ModelOps:
    """What a mechanism's export needs of a calibrated model, passed in by the layer above (so that
    the mechanism imports nothing above it): ``commands(model, poses, labels=None)`` gives the
    actuator values that take the model to target poses, ``predict_rotations(model, d)`` where
    actuator values take it."""

    commands: Callable
    predict_rotations: Callable


class Mechanism(abc.ABC):
    """The interface; one instance per mechanism, registered in :mod:`psu_opt.mechanisms`."""

    #: The config's ``mechanism:`` value, and a name for messages and reports.
    name: str
    title: str
    #: Pose columns of targets and commands files, in order, and the measurement CSV's columns: the
    #: actuator values, or instead the commanded pose.
    pose_columns: tuple[str, ...]
    actuator_columns: tuple[str, ...]
    #: The catalog names of the actuators' zero errors, one per actuator in order (the 3-PSU&S's
    #: sliders' home offsets, a hexapod's leg-encoder zeros); empty where the mechanism names none.
    actuator_zero_errors: tuple[str, ...] = ()
    command_columns: tuple[str, ...]
    #: The measurement kinds (:mod:`psu_opt.measurement`) this mechanism's data may be, and why the
    #: others are refused (for the message).
    measurement_kinds: tuple[str, ...]
    measurement_reason: str = ""
    #: Its part of the error catalog (:class:`psu_opt.catalog.CatalogSpec`).
    catalog: CatalogSpec
    #: A workspace record has ``outside(poses) -> (N,) bool`` and ``describe() -> str`` (for messages).
    #: The error set identified when the config's ``identification.parameters`` is absent.
    default_parameters: str
    #: Config sections of its own: (required, optional) top-level keys.
    setup_keys: tuple[frozenset[str], frozenset[str]]

    # ---- set-up ---------------------------------------------------------------------------

    @abc.abstractmethod
    def read_setup(self, reader: Reader, top: dict, target_names: tuple[str, ...]) -> dict[str, Any]:
        """The config's own sections as records: ``{"geometry": ..., "workspace": ..., "limits": ...}``."""

    @abc.abstractmethod
    def setup_to_dict(self, config) -> dict:
        """The inverse of :meth:`read_setup`: the config sections that reload to the same records."""

    # ---- poses ----------------------------------------------------------------------------

    #: Whether a pose has a position of its own (a 6-DOF machine) besides its orientation; held-out
    #: accuracy then reports a position error too. The 3-PSU&S's position follows from its orientation.
    has_position: bool
    #: The pose coordinates' symbols for tables and plots (``ψ``), in the order of :attr:`pose_columns`.
    pose_symbols: tuple[str, ...]
    #: The per-coordinate pose errors, in the same order (e.g. ``dpsi``), their symbols (``Δψ``) and
    #: their output unit: ``deg`` or ``mm``.
    error_names: tuple[str, ...]
    error_symbols: tuple[str, ...]
    error_units: tuple[str, ...]
    #: Coordinates whose error means something only at some poses (:meth:`coordinate_defined`), by
    #: error name.
    coordinate_rules: dict[str, CoordinateRule]

    @abc.abstractmethod
    def poses_to_output(self, poses: np.ndarray) -> np.ndarray:
        """(N, k) poses in internal units (rad, mm) -> the pose columns' units (deg, mm)."""

    @abc.abstractmethod
    def poses_from_output(self, values: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`poses_to_output`."""

    @abc.abstractmethod
    def frames_of(self, kinematics, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, k) poses (internal units) -> (R (N, 3, 3), position of the platform's reference point
        (N, 3) mm), with the mechanism's nominal ``kinematics`` (:meth:`kinematics`); a
        :class:`PoseFrames` gives its own frames."""

    @abc.abstractmethod
    def poses_of(self, R: np.ndarray, p_mm: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`frames_of`: (N, k) poses of frames (R, p), internal units."""

    @abc.abstractmethod
    def coordinate_errors(self, R_target: np.ndarray, p_target: np.ndarray, R_reached: np.ndarray,
                          p_reached: np.ndarray) -> np.ndarray:
        """(N, k) reached minus target, per pose coordinate, in :attr:`error_units`."""

    @abc.abstractmethod
    def coordinate_defined(self, poses: np.ndarray) -> np.ndarray:
        """(N, k) bool: where a coordinate's error means something at the target poses (internal
        units); the 3-PSU&S's dpsi only at a tilt of 5 deg or more."""

    @abc.abstractmethod
    def pose_view(self, workspace) -> dict:
        """How to draw poses over the workspace: the fields of a :class:`psu_opt.plots.PoseView`
        (``layout`` ``pairs`` serves any mechanism)."""

    @abc.abstractmethod
    def sample_poses(self, workspace, n: int, rng: np.random.Generator, margin_deg: float = 0.0) -> np.ndarray:
        """(n, k) pose coordinates in internal units, uniform over the workspace box, from ``rng``."""

    @abc.abstractmethod
    def gauge(self, config) -> dict[str, tuple[str, ...]]:
        """Per ``tracker.registration.estimate``: the catalog entries fixed at 0, in order and only
        where the data cannot tell them from the registration, so that the base frame is defined
        (a function of the config, since which entries serve may depend on the geometry)."""

    #: The catalog transforms (:attr:`~psu_opt.catalog.ErrorEntry.transform`) whose entries place the
    #: machine on its base: the 3-PSU&S's rails and S-joint height (``01``), the hexapod's base joints
    #: (``B``). Where the registration's rotation is held (``fixed``, ``translation``), an error of it
    #: can hide in these, so the verdict names one beyond a few tolerances (:meth:`base_side`,
    #: :func:`psu_opt.identification.verdict.judge`).
    base_side_transforms: tuple[str, ...] = ()

    def base_side(self, catalog, names) -> list[str]:
        """The entries among ``names`` (in their order) that place the machine on its base: those of
        :attr:`base_side_transforms` in ``catalog``."""
        return [n for n in names if catalog.entry(n).transform in self.base_side_transforms]

    def null_families(self, config, names: list[str]) -> tuple:
        """The families of null directions this mechanism knows by name, for the identifiability
        report to count (:func:`psu_opt.identification.identifiability.family_counts`): each
        (what it is, vectors (k, len(names)) in user units over ``names``, entries free to go with
        them). None by default."""
        return ()

    # ---- kinematics -----------------------------------------------------------------------

    @abc.abstractmethod
    def kinematics(self, geometry, workspace=None):
        """The cached nominal kinematics of ``geometry``, forward solves seeded over ``workspace``."""

    @abc.abstractmethod
    def chain(self, config):
        """The cached exact erroneous chain of a config (geometry, targets, workspace seeds)."""

    @abc.abstractmethod
    def linear_model(self, chain):
        """The first-order error model of ``chain``: pose twist per unit error at nominal poses,
        ``jc_poses(poses) -> (N, 6, n)`` at poses ((N, k) or :class:`PoseFrames`), twist (v; w) at
        O' in base axes."""

    @abc.abstractmethod
    def platform_origin(self, geometry, R):
        """The platform's reference point for orientations R (NumPy (..., 3, 3) or a CasADi 3x3)."""

    # ---- limits ---------------------------------------------------------------------------

    @abc.abstractmethod
    def limits_to_dict(self, config) -> dict:
        """The config's ``limits`` section that reloads to its limits record."""

    #: Whether ``plan``'s K design poses its lower eigenvalue constraint whitened by the uniform
    #: design (psu_opt.design.conic): the same problem, which Clarabel solves where cond M* is near
    #: 1e8; the unscaled form stops at Clarabel's first step or inaccurate there.
    k_design_whitened: bool = True

    # ---- export ---------------------------------------------------------------------------

    #: The nominal inverse kinematics by name, for messages (the 3-PSU&S's: ``Eq. 3``).
    nominal_inverse_name: str = "the nominal inverse kinematics"
    #: Why the export may deviate from the full model, and what to do then (for the warning above
    #: ``--max-deviation-deg``).
    export_limitation: str = "use compensate's commands where that matters"

    @abc.abstractmethod
    def export(self, model, grid: bool, ops: ModelOps, progress=None) -> tuple[dict, int]:
        """The controller export of a calibrated ``model`` (``grid``: the grid form, where the
        mechanism has one; else an :class:`~psu_opt.exceptions.InputError` saying why), and the
        number of seeded workspace poses its stated deviation from the full model is sampled over;
        ``progress(step)``, when given, is called with each step's name as it is done."""

    @abc.abstractmethod
    def within_limits(self, config, frames: PoseFrames, d_mm: np.ndarray) -> np.ndarray:
        """(K,) whether each pose (its :class:`PoseFrames`, and the actuator values ``d_mm`` there)
        keeps the set-up's stroke and joint limits."""

    def limit_checks(self, config, frames: PoseFrames, d_mm: np.ndarray) -> dict[str, np.ndarray]:
        """(K,) whether each pose keeps each of the set-up's stroke and joint limits, by the key of
        the config's ``limits`` section that sets it (``stroke_mm``; dotted where nested:
        ``joint_cone_deg.base``), only those the config sets; :meth:`within_limits` is their
        conjunction. By default one entry, ``limits``, from :meth:`within_limits` (a mechanism that
        names its limits apart overrides this)."""
        if not config.limits.any():
            return {}
        return {"limits": np.asarray(self.within_limits(config, frames, d_mm), dtype=bool)}

    @abc.abstractmethod
    def visible_targets(self, config, frames: PoseFrames) -> np.ndarray:
        """(K, T) whether the tracker sees each target at each pose (its :class:`PoseFrames`)."""
