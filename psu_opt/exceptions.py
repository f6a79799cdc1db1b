"""The one exception type a user is meant to read, and the one way to name a bad row in it."""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable, Sequence

if TYPE_CHECKING:  # NumPy is imported where it is used, so that importing psu_opt does not load it
    import numpy as np


class InputError(Exception):
    """A user's mistake: bad config, bad CSV, unreachable pose, solve that failed.

    The message is a single line that names the file, the row or key, and what is wrong, so that
    the CLI can print it as it is and exit non-zero, without a traceback.
    """

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


class FitRefused(Exception):
    """A fit that ran but cannot be handed over as it is: ``exit_status`` 3 (it did not converge)
    or 4 (warnings under ``--strict``). The message is one line, like an :class:`InputError`'s."""

    def __init__(self, message: str, exit_status: int):
        super().__init__(" ".join(str(message).split()))
        self.exit_status = exit_status


def raise_first_bad_row(bad: np.ndarray, labels: Sequence[str] | None, message: Callable[[int, str], str],
                        more: str = "more") -> None:
    """Raise :class:`InputError` for the first row flagged in ``bad`` ((N,) bool); nothing if none.

    ``message(k, name)`` describes row k, named ``labels[k]`` (``pose k`` without labels); the
    count of further bad rows is appended as ``; N more``.
    """
    import numpy as np

    rows = np.flatnonzero(bad)
    if rows.size:
        k = int(rows[0])
        name = labels[k] if labels is not None else f"pose {k}"
        raise InputError(message(k, name) + (f"; {rows.size - 1} {more}" if rows.size > 1 else ""))
