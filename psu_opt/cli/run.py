"""``psu-opt run``: run a YAML experiment and write its report."""

from __future__ import annotations

from psu_opt.cli._common import _wrote_report, integer


def _cmd_run(args) -> None:
    from psu_opt.exceptions import OptionError
    from psu_opt.experiments import run_experiment
    from psu_opt.experiments.sweep import scheduler_wait

    if args.scheduler_timeout is not None:
        if args.scheduler is None:
            raise OptionError("{scheduler_timeout}: only with {scheduler} (how long trials wait for a Dask worker)",
                              ("scheduler_timeout", "scheduler"))
        scheduler_wait(args.scheduler_timeout)  # refused before any work
    found: list[str] = []
    out = run_experiment(args.experiment, args.out, progress=not args.quiet, headlines=found, force=args.force,
                         workers=args.workers, scheduler=args.scheduler, scheduler_timeout=args.scheduler_timeout)
    for line in found:
        print(line)
    print(_wrote_report(out))


def add_parser(sub) -> None:
    e = sub.add_parser("run", help="run a YAML experiment and write its report, plots and results")
    e.add_argument("experiment", help="experiment YAML (paths inside resolve relative to it)")
    e.add_argument("--out", required=True, help="output directory (replaced whole on success; a directory "
                   "psu-opt did not write is refused without --force; checked, and locked against a second run, "
                   "before any work)")
    e.add_argument("--force", action="store_true",
                   help="replace DIR even if it is a non-empty directory that psu-opt did not write (never one "
                   "that holds a file the run reads)")
    where = e.add_mutually_exclusive_group()
    where.add_argument("--workers", type=integer("a number of workers"), default=1,
                       help="run independent trials on N local processes (default 1: in this process)")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run independent trials on a Dask distributed scheduler, tcp://host:port (e.g. "
                       "tcp://host:8786); it must answer within a few seconds")
    e.add_argument("--scheduler-timeout", default=None, metavar="S",
                   help="with --scheduler: stop the run once the scheduler has had no worker (or has not answered) "
                   "for S seconds, with status 2 (default 300; a notice at once when it has none; a worker that "
                   "joins meanwhile ends the wait)")
    e.set_defaults(func=_cmd_run)

