"""The ``psu-opt`` command line (contract in psu_opt/data/interfaces.md, the same as docs/interfaces.md).

Every user mistake ends as one line on stderr and a non-zero exit status, never a traceback. Each
command is a module of this package (its ``_cmd_*`` function and its ``add_parser``); what they
share is in ``_common``.
"""

from __future__ import annotations

import os

# One BLAS thread, set before NumPy loads (psu_opt itself does not load it): small SVDs and QRs
# stall with several threads on a loaded machine, and starting the thread pool costs CPU. A value
# the user set is kept; threadpoolctl holds the limit at one thread around every command as well.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import sys  # noqa: E402

#: What an interrupted command prints, and its exit status (128 + SIGINT).
INTERRUPTED, INTERRUPTED_STATUS = "psu-opt: interrupted", 130

# Ctrl-C while these load (NumPy takes a while) is an interrupt like any other: one line, 130.
try:
    import argparse  # noqa: E402
    import contextlib  # noqa: E402
    import logging  # noqa: E402

    from psu_opt import __version__  # noqa: E402
    from psu_opt.cli import (calibrate, compensate, errors, example, export, plan, predict,  # noqa: E402
                             register, run, simulate, validate)
    from psu_opt.cli import import_  # noqa: E402
    from psu_opt.cli._common import (_KeepPaths, _Parser,  # noqa: E402
                                     _sigint_recorded, _WithoutCasadiInterrupt, contract_path,
                                     user_message)
    from psu_opt.cli.example import EXAMPLE_FILES  # noqa: E402
    from psu_opt.cli.plan import PLAN_MEMORY_SHARE, plan_sidecar_path  # noqa: E402
    from psu_opt.cli.validate import validation_lines  # noqa: E402
    from psu_opt.exceptions import FitRefused, InputError, NumericalFailure  # noqa: E402
except KeyboardInterrupt:
    from psu_opt._interrupt import forget_unhandled_interrupt

    print(INTERRUPTED, file=sys.stderr)
    forget_unhandled_interrupt()
    raise SystemExit(INTERRUPTED_STATUS) from None

__all__ = ["EXAMPLE_FILES", "INTERRUPTED", "INTERRUPTED_STATUS", "PLAN_MEMORY_SHARE",
           "build_parser", "contract_path", "main", "plan_sidecar_path", "validation_lines"]


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="psu-opt", formatter_class=_KeepPaths, description="Kinematic calibration of parallel "
                "manipulators with a laser tracker: the 3-PSU&S (mechanism: psu_s, the default) and the "
                "Gough-Stewart hexapod (mechanism: gough_stewart). Lengths are in mm and user-facing angles in degrees. The formats "
                f"and commands are documented in {contract_path()} (installed with psu_opt).")
    p.add_argument("-v", "--verbose", action="store_true", help="log solver progress, list everything")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.add_argument("--version", action="version", version=f"psu-opt {__version__}")
    # -v and -q also after the command name; SUPPRESS keeps a flag given before it.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="log solver progress, list everything")
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS, help="no progress bars")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add = sub.add_parser
    sub.add_parser = lambda *a, **k: _add(*a, parents=[common], **k)

    compensate.add_parser(sub)
    predict.add_parser(sub)
    calibrate.add_parser(sub)
    simulate.add_parser(sub)
    plan.add_parser(sub)
    validate.add_parser(sub)
    export.add_parser(sub)
    errors.add_parser(sub)
    example.add_parser(sub)
    register.add_parser(sub)
    import_.add_parser(sub)
    run.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one command; its exit status. Ctrl-C anywhere, inside CasADi and IPOPT too, is one line
    and status 130."""
    interrupted: list[int] = []
    try:
        with _sigint_recorded(interrupted), contextlib.redirect_stderr(_WithoutCasadiInterrupt(sys.stderr)):
            status = _main(argv, interrupted)
    except KeyboardInterrupt:
        status = INTERRUPTED_STATUS
    except (RuntimeError, SystemError):
        # CasADi turns a KeyboardInterrupt raised inside its callbacks into one of these.
        if not interrupted:
            raise
        status = INTERRUPTED_STATUS
    if interrupted or status == INTERRUPTED_STATUS:
        print(INTERRUPTED, file=sys.stderr)
        return INTERRUPTED_STATUS
    return status


def entry() -> int:
    """The process's own entry point (``psu-opt``, ``python -m psu_opt``): :func:`main`, then Ctrl-C
    ignored while Python tears the process down. The command has done and said all it does by then;
    a Ctrl-C in those last tens of milliseconds ended the process by the signal, without a word."""
    import signal
    import threading

    try:
        status = main()
    except KeyboardInterrupt:  # in main's last lines, after its own handling ended
        print(INTERRUPTED, file=sys.stderr)
        status = INTERRUPTED_STATUS
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if status == INTERRUPTED_STATUS:
        from psu_opt._interrupt import forget_unhandled_interrupt

        forget_unhandled_interrupt()
    return status


def _main(argv: list[str] | None, interrupted: list[int]) -> int:
    args = build_parser().parse_args(argv)
    args.interrupted = interrupted
    if getattr(args, "seed", 0) < 0:
        print(f"psu-opt {args.command}: error: --seed: expected a non-negative integer, got {args.seed}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        # Small SVDs and QRs stall with a multi-threaded BLAS on a loaded machine: one thread.
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            args.func(args)
    except (InputError, NumericalFailure, FitRefused) as exc:
        if interrupted:  # a solve cut short by Ctrl-C, reported as a failure
            return INTERRUPTED_STATUS
        print(f"psu-opt: error: {user_message(exc)}", file=sys.stderr)
        return exc.exit_status if isinstance(exc, FitRefused) else 2
    except BrokenPipeError:
        # The reader went away (`psu-opt errors | head`): stop quietly, as other tools do.
        sys.stdout = open(os.devnull, "w")
        return 0
    return 0

