"""The full study: several experiments run from one file into one report (the README's main job)."""

from __future__ import annotations

import time

from psu_opt.exceptions import InputError
from psu_opt.experiments.report import Report, markdown_table

DEFAULTS = {"parts": ["verify_error_model.yaml", "sensitivity.yaml", "simulate_calibration.yaml",
                      "compensation.yaml", "paper_table6.yaml", "pose_planning.yaml"]}


def run(ctx) -> Report:
    from psu_opt.experiments.runner import Context, _kinds, load_experiment

    parts = ctx.options["parts"]
    if not parts or not all(isinstance(p, str) for p in parts):
        raise InputError(f"{ctx.source}: options.parts: expected a non-empty list of experiment files")
    report = Report(title=ctx.name)
    rows, results = [], {}
    bodies = []
    for k, part in enumerate(parts, start=1):
        path = ctx.path(part)
        resolved, config = load_experiment(path)
        if resolved["kind"] == "study":
            raise InputError(f"{ctx.source}: options.parts: {part} is itself a study; studies do not nest")
        _, run_part = _kinds()[resolved["kind"]]
        t0 = time.perf_counter()
        sub = run_part(Context(name=resolved["title"], source=path, config=config, options=resolved["options"],
                               seed=resolved["seed"], progress=ctx.progress))
        seconds = time.perf_counter() - t0
        rows.append([k, resolved["title"], f"`{part}`", resolved["kind"], resolved["seed"], seconds])
        results[f"{k}_{resolved['kind']}"] = {"experiment": resolved, "seconds": seconds, **sub.results}
        bodies.append((sub, f"part{k}", f"Part {k}: {resolved['title']}"))
    report.text("Each part is a separate experiment file and can be run alone with `psu-opt run`; its resolved "
                "options are in `results.json`.\n\n" +
                markdown_table(["part", "title", "file", "kind", "seed", "time (s)"], rows, fmt="{:.1f}"))
    for sub, prefix, heading in bodies:
        report.include(sub, prefix, heading)
    report.results["parts"] = results
    return report
