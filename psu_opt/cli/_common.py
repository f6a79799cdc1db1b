"""What the commands share: the parser class, the column names, progress bars, the report line, and
the Ctrl-C handling."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
import time
from pathlib import Path


def user_message(exc: BaseException) -> str:
    """The line a user reads for a library exception: the options it names written as flags."""
    from psu_opt.exceptions import NamesOptions, flag

    return exc.spelled(flag) if isinstance(exc, NamesOptions) else str(exc)


def _shortened(message: str, limit: int = 60) -> str:
    """``message`` with every quoted value longer than ``limit`` characters cut, its length said:
    argparse quotes the whole of what was given, and a number of thousands of digits is no line."""
    import re

    def cut(m: re.Match) -> str:
        value = m.group(1)
        return m.group(0) if len(value) <= limit else f"'{value[:limit]}...' ({len(value)} characters)"

    return re.sub(r"'([^'\n]*)'", cut, message)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, as for every other user mistake
        self.exit(2, f"{self.prog}: error: {_shortened(message)} (see --help)\n")


#: The most digits an integer option takes: a count or a seed of more is no count or seed a user
#: means (and Python's int() refuses past 4,300 digits with a traceback of its own).
MAX_INTEGER_DIGITS = 40


def integer(what: str = "an integer"):
    """An argparse ``type``: a decimal integer of at most :data:`MAX_INTEGER_DIGITS` digits; anything
    else is argparse's one-line error, the value cut short. Its range is the command's to check
    (with the message that names the option's meaning)."""
    import re

    def parse(text: str) -> int:
        body = text.strip()
        if not re.fullmatch(r"[+-]?[0-9]+", body):
            raise argparse.ArgumentTypeError(f"expected {what}, got {_shown(text)}")
        digits = len(body.lstrip("+-"))
        if digits > MAX_INTEGER_DIGITS:
            raise argparse.ArgumentTypeError(f"expected {what}, got a number of {digits} digits "
                                             f"(at most {MAX_INTEGER_DIGITS})")
        return int(body)

    parse.__name__ = "integer"  # argparse names the type in its messages
    return parse


def _shown(text: str, limit: int = 40) -> str:
    return repr(text) if len(text) <= limit else f"{text[:limit]!r}... ({len(text)} characters)"


class _KeepPaths(argparse.HelpFormatter):
    """Wraps the description at spaces only, so that the contract's path is never cut in two."""

    def _fill_text(self, text, width, indent):
        import textwrap

        return textwrap.fill(" ".join(text.split()), width, initial_indent=indent, subsequent_indent=indent,
                             break_long_words=False, break_on_hyphens=False)


def contract_path() -> str:
    """Where the installed contract (formats and commands) is: psu_opt/data/interfaces.md."""
    from importlib.resources import files

    return str(files("psu_opt") / "data" / "interfaces.md")


#: Seconds between redraws of a progress bar while a step runs, on a terminal, so that its clock moves.
PROGRESS_TICK_S = 1.0


@contextlib.contextmanager
def _progress(total: int | None, desc: str, quiet: bool):
    """A tqdm bar on stderr whose ``step(name)`` advances it and names the step done (nothing if quiet);
    ``total`` None where the number of steps is not known ahead (a count of steps, no bar).

    The bar is shown once the first step is done (on a terminal, after PROGRESS_TICK_S already, and
    redrawn as often while a step runs, so that its clock moves): a refusal before any work is
    still the one line it says."""
    if quiet:
        yield lambda step: None
        return
    bar = _LazyBar(total, desc)
    stop = threading.Event()
    ticker = threading.Thread(target=bar.tick_until, args=(stop,), daemon=True) if _on_terminal(sys.stderr) else None
    if ticker is not None:
        ticker.start()
    try:
        yield bar.step
    finally:
        stop.set()
        if ticker is not None:
            ticker.join()
        bar.close()


class _LazyBar:
    """A tqdm bar made at its first step or tick (the ticker thread's and the steps' under one lock)."""

    def __init__(self, total: int | None, desc: str):
        self._args = {"total": total, "desc": desc, "leave": False, "unit": "step"}
        self._bar = None
        self._started = time.time()  # tqdm's clock: the bar's time counts from the command's start
        self._lock = threading.Lock()

    def _shown(self):
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(**self._args)
            self._bar.start_t = self._started
        return self._bar

    def step(self, name: str) -> None:
        with self._lock:
            bar = self._shown()
            bar.set_postfix_str(name, refresh=False)
            bar.update(1)

    def tick_until(self, stop: threading.Event) -> None:
        while not stop.wait(PROGRESS_TICK_S):
            with self._lock:
                self._shown().refresh()

    def close(self) -> None:
        with self._lock:
            if self._bar is not None:
                self._bar.close()


def _on_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no such method, or a closed stream
        return False


def _wrote_report(folder) -> str:
    """The line that says where a report went: report.md, and the same as a page for a browser."""
    return f"wrote report to {Path(folder) / 'report.md'} (open {Path(folder) / 'report.html'} in a browser)"


def _read_poses(path, mech):
    """A poses CSV for mechanism ``mech``: its actuator values (pose columns optional) or its pose
    columns alone (for the 3-PSU&S d1_mm..d3_mm, or psi_deg..phi_deg)."""
    from psu_opt.io import read_header, read_table

    header = read_header(path)
    if mech.actuator_columns[0] in header:
        return read_table(path, numeric=mech.actuator_columns, optional=mech.pose_columns)
    return read_table(path, numeric=mech.pose_columns)


@contextlib.contextmanager
def _sigint_recorded(seen: list[int]):
    """Ctrl-C raises KeyboardInterrupt as usual, and is also recorded in ``seen``: CasADi catches
    the exception inside a solve and raises another, or stops IPOPT as if the user asked."""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield  # not the process's own Ctrl-C (a host program's, or ignored as in a background job)
        return

    def handler(signum, frame):
        seen.append(signum)
        signal.default_int_handler(signum, frame)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class _WithoutCasadiInterrupt:
    """``sys.stderr`` less CasADi's own warning about a Ctrl-C it caught (the command says it once)."""

    def __init__(self, stream):
        self._stream = stream
        self._held = ""  # CasADi writes its warnings in pieces: a line of its is held until it ends

    def write(self, text: str) -> int:
        if not self._held and not text.startswith("CasADi - "):
            return self._stream.write(text)
        self._held += text
        while "\n" in self._held:
            line, _, self._held = self._held.partition("\n")
            if "KeyboardInterruptException" not in line:
                self._stream.write(line + "\n")
        return len(text)

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _unless_interrupted(args) -> None:
    """Before an output is written: a Ctrl-C that CasADi caught and turned into a failed solve or
    pose, which the command then went past, still stops it."""
    if getattr(args, "interrupted", None):
        raise KeyboardInterrupt

