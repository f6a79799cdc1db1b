"""The full study: several experiments run from one file into one report (the README's main job)."""

from __future__ import annotations

import dataclasses
import time

from psu_opt.exceptions import InputError, NumericalFailure
from psu_opt.experiments.options import Fail, option
from psu_opt.experiments.report import Report, markdown_table


@dataclasses.dataclass(frozen=True)
class StudyOptions:
    """Options of the ``study`` experiment."""

    parts: tuple[str, ...] = option(("verify_error_model.yaml", "sensitivity.yaml", "simulate_calibration.yaml",
                                     "compensation.yaml", "paper_table6.yaml", "pose_planning_main.yaml"),
                                    doc="the experiment files run as parts, relative to the study's file")

    def check(self, fail: Fail) -> None:
        if not self.parts:
            raise fail("parts", "expected a non-empty list of experiment files")


def run(ctx) -> Report:
    parts = ctx.options.parts
    report = Report(title=ctx.name)
    rows, results = [], {}
    bodies = []
    tick, close = ctx.progress_bar(len(parts), "study parts")
    for k, part in enumerate(parts, start=1):
        t0 = time.perf_counter()
        try:
            resolved, sub = ctx.run_part(ctx.path(part))
        except InputError as exc:
            raise InputError(f"{ctx.source}: options.parts: {part}: {exc}") from None
        except NumericalFailure as exc:
            raise exc.with_prefix(f"{ctx.source}: options.parts: {part}: ") from None
        seconds = time.perf_counter() - t0
        tick()
        report.headlines += [f"part {k} ({resolved['kind']}): {line}" for line in sub.headlines]
        rows.append([k, resolved["title"], f"`{part}`", resolved["kind"], resolved["seed"], seconds])
        results[f"{k}_{resolved['kind']}"] = {"experiment": resolved, "seconds": seconds, **sub.results}
        bodies.append((sub, f"part{k}", f"Part {k}: {resolved['title']}"))
    report.text("Each part is a separate experiment file and can be run alone with `psu-opt run`; its resolved "
                "options are in `results.json`.\n\n" +
                markdown_table(["part", "title", "file", "kind", "seed", "time (s)"], rows, fmt="{:.1f}"))
    for sub, prefix, heading in bodies:
        report.include(sub, prefix, heading)
    close()
    report.results["parts"] = results
    return report
