"""The exceptions a user is meant to read, and the one way to name a bad row in them.

Two families, never mixed: :class:`InputError` is a user's mistake (bad config, bad CSV, a value
that no set-up can take); :class:`NumericalFailure` and its subclasses are a computation that did not
give an answer (a pose the machine cannot reach, a chain that does not close, a design whose
information is singular, a solver that did not converge). The numerical types carry their data as
attributes, so that code that steers on them (a planner dropping a candidate, a study recording a
failed trial) catches exactly them and nothing else; a bug raising ``InputError`` or ``ValueError``
there is not swallowed. Every ``str()`` is one line the CLI prints (exit status 2).

The library does not know the CLI's flags. A message about an argument the CLI takes as an option
(``criterion``, ``poses``, ``workers``, ``out``, ``force``, ...) is a template with ``{name}``
where the option stands (:class:`OptionError`, or a :class:`SingularDesign` given ``options``):
``str()`` writes the library's name, :meth:`NamesOptions.spelled` another spelling, which is how
the CLI writes its flags (``--criterion``).
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Callable, Sequence

if TYPE_CHECKING:  # NumPy is imported where it is used, so that importing psu_opt does not load it
    import numpy as np


class NamesOptions:
    """A message that names options: ``template`` with ``{name}`` for each of ``options``."""

    template: str | None = None
    options: tuple[str, ...] = ()

    def _name_options(self, template: str, options: Sequence[str]) -> str:
        self.template, self.options = " ".join(str(template).split()), tuple(options)
        return self.spelled(lambda name: name)

    def spelled(self, spell: Callable[[str], str]) -> str:
        """The message, each option written as ``spell(name)``."""
        if self.template is None:
            return str(self)
        out = self.template
        for name in self.options:
            out = out.replace("{" + name + "}", spell(name))
        return out


def option_names(template: str, known: Sequence[str]) -> tuple[str, ...]:
    """Which of ``known`` option names stand in ``template`` as ``{name}``."""
    return tuple(name for name in known if "{" + name + "}" in template)


def flag(option: str) -> str:
    """The command line's flag of a library option name: ``allow_outside_workspace`` ->
    ``--allow-outside-workspace`` (how the edge, the CLI and the report writers, spells options)."""
    return "--" + option.replace("_", "-")


def spell_options(template: str, options: Sequence[str], spell: Callable[[str], str] = lambda name: name) -> str:
    """``template`` with each ``{name}`` of ``options`` written as ``spell(name)``: a library sentence
    that names options (a warning, a record's text), for the edge to write as flags."""
    out = template
    for name in options:
        out = out.replace("{" + name + "}", spell(name))
    return out


class InputError(Exception):
    """A user's mistake: bad config, bad CSV, a value out of range.

    The message is a single line that names the file, the row or key, and what is wrong, so that
    the CLI can print it as it is and exit non-zero, without a traceback.
    """

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


class OptionError(NamesOptions, InputError):
    """Bad input through an argument the CLI takes as an option: ``template`` with ``{name}`` for
    each of ``options`` (library names), e.g. ``OptionError("{criterion}: expected one of D, A",
    ("criterion",))``; ``str()`` is ``criterion: expected one of D, A``, and the CLI writes
    ``--criterion: expected one of D, A``."""

    def __init__(self, template: str, options: Sequence[str] = ()):
        super().__init__(self._name_options(template, options))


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
        if getattr(out, "template", None) is not None:
            out.template = " ".join(f"{prefix}{out.template}".split())
        return out


class _PoseFailure(NamesOptions, NumericalFailure):
    """A failure at one pose: ``pose`` (its label, or ``pose k``), ``index`` (its row) and
    ``values`` (what the pose was given as: angles in rad or slider readings in mm), ``None`` where
    not known. ``options``: the options ``message`` names as ``{name}``, as for :class:`OptionError`."""

    def __init__(self, message: str, pose: str | None = None, index: int | None = None,
                 values: tuple[float, ...] | None = None, options: Sequence[str] = ()):
        super().__init__(self._name_options(message, options) if options else message)
        self.pose, self.index = pose, index
        self.values = None if values is None else tuple(float(v) for v in values)


class UnreachablePose(_PoseFailure):
    """A target the machine (nominal or calibrated) cannot be commanded to: no real inverse, or a
    command that reaches another assembly branch. ``values``: the target angles in rad."""


class ChainNotClosed(_PoseFailure):
    """The loop-closure (or forward position) solve did not converge at a pose. ``values``: the
    slider readings in mm; ``residual``: the residual left, where known."""

    def __init__(self, message: str, pose: str | None = None, index: int | None = None,
                 values: tuple[float, ...] | None = None, residual: float | None = None, options: Sequence[str] = ()):
        super().__init__(message, pose, index, values, options)
        self.residual = None if residual is None else float(residual)


class SingularDesign(NamesOptions, NumericalFailure):
    """Rank-deficient information: ``rank`` (what the design determines, where known) of ``needed``
    (the identifiable parameters). ``options``: the options ``message`` names as ``{name}`` (the
    planner's ``{poses}``), as for :class:`OptionError`."""

    def __init__(self, message: str, rank: int | None = None, needed: int | None = None,
                 options: Sequence[str] = ()):
        super().__init__(self._name_options(message, options) if options else message)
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
