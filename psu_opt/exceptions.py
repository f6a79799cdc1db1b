"""The exceptions a user is meant to read, and the one way to name a bad row in them.

Two families, never mixed: :class:`InputError` is a user's mistake (bad config, bad CSV, a value
that no set-up can take); :class:`NumericalFailure` and its subclasses are a computation that did not
give an answer (a pose the machine cannot reach, a chain that does not close, a design whose
information is singular, a solver that did not converge). The numerical types carry their data as
attributes, so that code that steers on them (a planner dropping a candidate, a study recording a
failed trial) catches exactly them and nothing else; a bug raising ``InputError`` or ``ValueError``
there is not swallowed. Every ``str()`` is one line the CLI prints as it is (exit status 2).
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Callable, Sequence

if TYPE_CHECKING:  # NumPy is imported where it is used, so that importing psu_opt does not load it
    import numpy as np


class InputError(Exception):
    """A user's mistake: bad config, bad CSV, a value out of range.

    The message is a single line that names the file, the row or key, and what is wrong, so that
    the CLI can print it as it is and exit non-zero, without a traceback.
    """

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


class NumericalFailure(Exception):
    """A computation that did not give an answer; the base of the numerical failure types.

    The message is one line like an :class:`InputError`'s; the CLI prints it and exits 2.
    """

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))

    def with_prefix(self, prefix: str) -> NumericalFailure:
        """The same failure, of the same type and with the same data, its message led by ``prefix``."""
        out = copy.copy(self)
        out.args = (" ".join(f"{prefix}{self}".split()),)
        return out


class _PoseFailure(NumericalFailure):
    """A failure at one pose: ``pose`` (its label, or ``pose k``), ``index`` (its row) and
    ``values`` (what the pose was given as: angles in rad or slider readings in mm), ``None`` where
    not known."""

    def __init__(self, message: str, pose: str | None = None, index: int | None = None,
                 values: tuple[float, ...] | None = None):
        super().__init__(message)
        self.pose, self.index = pose, index
        self.values = None if values is None else tuple(float(v) for v in values)


class UnreachablePose(_PoseFailure):
    """A target the machine (nominal or calibrated) cannot be commanded to: no real inverse, or a
    command that reaches another assembly branch. ``values``: the target angles in rad."""


class ChainNotClosed(_PoseFailure):
    """The loop-closure (or forward position) solve did not converge at a pose. ``values``: the
    slider readings in mm; ``residual``: the residual left, where known."""

    def __init__(self, message: str, pose: str | None = None, index: int | None = None,
                 values: tuple[float, ...] | None = None, residual: float | None = None):
        super().__init__(message, pose, index, values)
        self.residual = None if residual is None else float(residual)


class SingularDesign(NumericalFailure):
    """Rank-deficient information: ``rank`` (what the design determines, where known) of ``needed``
    (the identifiable parameters)."""

    def __init__(self, message: str, rank: int | None = None, needed: int | None = None):
        super().__init__(message)
        self.rank = None if rank is None else int(rank)
        self.needed = None if needed is None else int(needed)


class NoConvergence(NumericalFailure):
    """A solver that ended without a usable answer; ``status``: what the solver reported."""

    def __init__(self, message: str, status: str | None = None):
        super().__init__(message)
        self.status = status


class FitRefused(Exception):
    """A fit that ran but cannot be handed over as it is: ``exit_status`` 3 (it did not converge)
    or 4 (warnings under ``--strict``). The message is one line, like an :class:`InputError`'s."""

    def __init__(self, message: str, exit_status: int):
        super().__init__(" ".join(str(message).split()))
        self.exit_status = exit_status


def raise_first_bad_row(bad: np.ndarray, labels: Sequence[str] | None, message: Callable[[int, str], str],
                        more: str = "more", error: Callable[[str, int, str], Exception] | None = None) -> None:
    """Raise :class:`InputError` for the first row flagged in ``bad`` ((N,) bool); nothing if none.

    ``message(k, name)`` describes row k, named ``labels[k]`` (``pose k`` without labels); the
    count of further bad rows is appended as ``; N more``. ``error(text, k, name)``, where given,
    builds the exception instead (a numerical failure type carrying the row's data).
    """
    import numpy as np

    rows = np.flatnonzero(bad)
    if rows.size:
        k = int(rows[0])
        name = labels[k] if labels is not None else f"pose {k}"
        text = message(k, name) + (f"; {rows.size - 1} {more}" if rows.size > 1 else "")
        raise (InputError(text) if error is None else error(text, k, name))
