"""A report: Markdown text, the same as an HTML page, PNG figures and a JSON results file, written
atomically together."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from psu_opt.experiments.html_report import report_html
from psu_opt.io import atomic_directory, dump_yaml, plain_data


def _jsonable(x: Any) -> Any:
    return plain_data(x, nonfinite_as_text=True)


def error_panels(mech, errors: dict, defined=None) -> tuple:
    """The panels of an error figure for :func:`psu_opt.plots.error_curves`, from a mechanism's
    pose errors ``{series: PoseErrors}``: the geodesic orientation error, the position error where
    the mechanism's poses have one, then one signed panel per pose coordinate (for the 3-PSU&S Δψ,
    Δθ, Δφ, the paper's Fig. 13). With ``defined`` ((P, k) bool, the mechanism's
    ``coordinate_defined``), a coordinate with a rule is drawn where it is defined only."""
    from psu_opt.plots import Panel, geodesic_panel, position_panel

    panels = [geodesic_panel({k: e.geodesic_deg for k, e in errors.items()})]
    if mech.has_position and all(e.position_mm is not None for e in errors.values()):
        panels.append(position_panel({k: e.position_mm for k, e in errors.items()}))
    for j, (name, symbol, unit) in enumerate(zip(mech.error_names, mech.error_symbols, mech.error_units)):
        rule = mech.coordinate_rules.get(name)
        mask = None if defined is None or rule is None else np.asarray(defined, dtype=bool)[:, j]
        panels.append(Panel(symbol, unit, {k: e.coordinates[:, j] for k, e in errors.items()}, "symlog", mask,
                            "" if mask is None else rule.caption))
    return tuple(panels)


def pose_view(mech, workspace):
    """How :func:`psu_opt.plots.workspace_poses` draws the mechanism's poses over ``workspace``
    (for the 3-PSU&S the paper's Fig. 8: tilt direction ψ around, tilt θ outwards, coloured by φ)."""
    from psu_opt.plots import PoseView

    return PoseView(**mech.pose_view(workspace))


#: Marks a fit that did not converge, in tables and legends.
NOT_CONVERGED_MARK = "†"


def fit_status(fit) -> dict:
    """What a results file records of a fit's verdict."""
    return {"status": fit.solver.status, "converged": fit.verdict.converged, "warnings": list(fit.verdict.warnings),
            "rejected_readings": len(fit.rejected)}


def marked(label: str, fit) -> str:
    """``label``, marked when ``fit`` did not converge."""
    return label if fit.verdict.converged else f"{label} {NOT_CONVERGED_MARK}"


def unconverged_text(fits: dict) -> str | None:
    """A sentence naming the fits (``{name: fit}``) that did not converge, or None when all did."""
    bad = [name for name, f in fits.items() if not f.verdict.converged]
    if not bad:
        return None
    return (f"{NOT_CONVERGED_MARK} Did not converge, values are the last iterate: {', '.join(map(str, bad))} "
            f"({len(bad)} of {len(fits)} fits).")


def table_cell(v: Any, fmt: str = "{:.4g}") -> str:
    """One cell of a Markdown table: floats by ``fmt``; ``|`` escaped as ``\\|`` (a cell such as
    ``max |Δψ|`` would otherwise split in two) and line breaks made spaces (one would end the table)."""
    text = fmt.format(v) if isinstance(v, (float, np.floating)) else str(v)
    return " ".join(text.replace("|", "\\|").splitlines())


def markdown_table(header: list[str], rows: list[list[Any]], fmt: str = "{:.4g}") -> str:
    """A Markdown (GFM) table; every cell, header and body, through :func:`table_cell`."""
    lines = ["| " + " | ".join(table_cell(h, fmt) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(table_cell(v, fmt) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def write_report_text(folder: Path, text: str, title: str) -> None:
    """report.md and report.html, both from the Markdown ``text``, into ``folder``, which holds the
    figures the text shows (report.html embeds them). Both are made before either is written;
    ``folder`` is the temporary directory :func:`~psu_opt.io.atomic_directory` puts in place whole."""
    page = report_html(text, folder, title)
    (folder / "report.md").write_text(text, encoding="utf-8")
    (folder / "report.html").write_text(page, encoding="utf-8")


@dataclass
class Report:
    """Collects the parts of an experiment's output; :meth:`write` puts them on disk."""

    title: str
    sections: list[str] = field(default_factory=list)
    figures: list[tuple[str, str, Callable[[Path], None]]] = field(default_factory=list)
    results: dict[str, Any] = field(default_factory=dict)
    #: One to three lines of what the experiment found, formatted from its results; ``run``
    #: prints them (a study prints each part's).
    headlines: list[str] = field(default_factory=list)

    def text(self, markdown: str) -> None:
        self.sections.append(markdown.strip())

    def figure(self, filename: str, caption: str, draw: Callable[[Path], None]) -> None:
        """Register a figure; ``draw(path)`` writes the PNG when the report is written."""
        self.figures.append((filename, caption, draw))
        self.sections.append(f"![{caption}]({filename})\n\n*{caption}*")

    def include(self, other: "Report", prefix: str, heading: str) -> None:
        """Append another report as one part: headings demoted, figures renamed with ``prefix``."""
        renames = {f: f"{prefix}_{f}" for f, _, _ in other.figures}
        self.sections.append(f"## {heading}")
        for sec in other.sections:
            for old, new in renames.items():
                sec = sec.replace(f"]({old})", f"]({new})")
            self.sections.append("\n".join("#" + line if line.startswith("#") else line for line in sec.split("\n")))
        self.figures += [(renames[f], c, d) for f, c, d in other.figures]

    def write(self, out_dir: str | Path, provenance: dict[str, Any], config_text: str, force: bool = False,
              force_hint: str = "give {force} to replace it, or another {out}") -> Path:
        """Write report.md, report.html, the figures, results.json and the configuration into
        ``out_dir``, whole or not at all; a non-empty directory psu-opt did not write is refused unless ``force``,
        with ``force_hint`` (``{force}``, ``{out}``, ``{report}`` name options: :data:`psu_opt.io.OPTIONS`)."""
        out = Path(out_dir)
        with atomic_directory(out, force, force_hint) as tmp:
            for filename, _, draw in self.figures:
                draw(tmp / filename)
            # An experiment's report says which experiment file it ran; a command's, what it read.
            intro = self._provenance_md(provenance) if "experiment" in provenance else provenance["summary"]
            body = [f"# {self.title}", intro] + self.sections
            write_report_text(tmp, "\n\n".join(body) + "\n", self.title)
            results = {"provenance": provenance, **self.results}
            (tmp / "results.json").write_text(json.dumps(_jsonable(results), indent=2) + "\n")
            (tmp / "config.yaml").write_text(config_text)
            if "experiment" in provenance:
                (tmp / "experiment.yaml").write_text(dump_yaml(_jsonable(provenance["experiment"])))
        return out

    @staticmethod
    def _provenance_md(p: dict[str, Any]) -> str:
        return (f"Experiment `{p['experiment_file']}` (kind `{p['experiment']['kind']}`), seed "
                f"{p['experiment']['seed']}, config `{p['config_file']}`, psu_opt {p['version']}. "
                "The resolved experiment and configuration are in `experiment.yaml` and `config.yaml`; "
                "the figures below are also in `results.json`.")
