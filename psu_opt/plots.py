"""All plotting lives here: the only module that imports matplotlib."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np


def _pyplot():
    """matplotlib.pyplot on the Agg backend, imported where a figure is drawn: a module that imports
    this one only to draw later (an experiment, whose sweep workers draw nothing) does not pay
    matplotlib's 0.3-0.4 s at its own import."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plain_log_ticks(ax, axis: str = "y") -> None:
    """Plain numbers (0.01, 1e-05) on a log axis instead of rotated-looking superscript powers."""
    from matplotlib.ticker import FuncFormatter, LogLocator

    target = ax.yaxis if axis == "y" else ax.xaxis
    limits = ax.get_ylim if axis == "y" else ax.get_xlim

    def minor(v, _):  # 2 and 5 times a decade labelled too where the axis spans under two decades,
        lo, hi = sorted(limits())  # every minor tick under one (there the locator falls back to linear steps)
        if lo <= 0 or np.log10(hi / lo) >= 2:
            return ""
        if np.log10(hi / lo) < 1:
            return f"{v:.3g}"
        mantissa = v / 10.0 ** np.floor(np.log10(v) + 1e-9)
        return f"{v:g}" if any(abs(mantissa - m) < 1e-6 for m in (2.0, 5.0)) else ""

    target.set_major_locator(LogLocator(base=10, numticks=6))
    target.set_minor_locator(LogLocator(base=10, subs=(2.0, 5.0), numticks=12))
    target.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    target.set_minor_formatter(FuncFormatter(minor))


def _save(fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)


def condition_maps(path: Path, psi_deg: np.ndarray, theta_deg: np.ndarray, phi_deg: np.ndarray,
                   cond: np.ndarray) -> None:
    """One polar map of cond(Jx) over (psi, theta) per torsion slice; cond is (psi, theta, phi)."""
    n = len(phi_deg)
    fig, axes = _pyplot().subplots(1, n, figsize=(3.6 * n, 3.8), subplot_kw={"projection": "polar"})
    axes = np.atleast_1d(axes)
    vmax = np.nanpercentile(cond, 99)
    P, T = np.meshgrid(np.radians(psi_deg), theta_deg, indexing="ij")
    for k, ax in enumerate(axes):
        m = ax.pcolormesh(P, T, cond[:, :, k], shading="auto", vmin=np.nanmin(cond), vmax=vmax, cmap="viridis")
        ax.set_title(f"phi = {phi_deg[k]:.0f} deg", fontsize=9)
        ax.set_yticklabels([])
    fig.colorbar(m, ax=list(axes), shrink=0.8, label="cond(Jx), angular columns scaled by a")
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)


def histogram(path: Path, values: np.ndarray, xlabel: str, title: str, log: bool = False,
              overlay: np.ndarray | None = None, labels: tuple[str, str] = ("", "")) -> None:
    fig, ax = _pyplot().subplots(figsize=(6, 3.6))
    bins = np.geomspace(max(values.min(), 1e-300), values.max(), 50) if log else 50
    ax.hist(values, bins=bins, alpha=0.7, label=labels[0] or None, density=overlay is not None)
    if overlay is not None:
        ax.hist(overlay, bins=bins, alpha=0.5, label=labels[1] or None, density=True)
        ax.legend()
    if log:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count" if overlay is None else "density")
    ax.set_title(title)
    _save(fig, path)


def verification_bars(path: Path, table: dict, pose_names: list[str]) -> None:
    """Fig. 5: exact against linear position and orientation error per error and pose (exact solid,
    linear hatched in the same colour), and below, their orientation deviation relative to the
    error's largest exact orientation effect over the poses (the normalisation of the report's
    "largest relative orientation deviation", so that its maximum is that figure) on a log axis."""
    names = list(table)
    x = np.arange(len(names))
    fig, axes = _pyplot().subplots(3, 1, figsize=(10, 8.5), sharex=True)
    w = 0.8 / (2 * len(pose_names))
    colours = _pyplot().rcParams["axes.prop_cycle"].by_key()["color"]
    for k, pn in enumerate(pose_names):
        c = colours[k % len(colours)]
        off = (2 * k - len(pose_names)) * w
        for key_e, key_l, ax in (("dr_exact_mm", "dr_linear_mm", axes[0]), ("dalpha_exact_deg", "dalpha_linear_deg", axes[1])):
            ex = np.array([table[n][key_e][k] for n in names])
            li = np.array([table[n][key_l][k] for n in names])
            ax.bar(x + off, ex, w, color=c, label=f"exact, pose {pn}")
            ax.bar(x + off + w, li, w, color="white", edgecolor=c, hatch="///", label=f"linear, pose {pn}")
        ex = np.array([np.max(table[n]["dalpha_exact_deg"]) for n in names])
        dev = np.array([table[n]["dev_alpha_deg"][k] for n in names])
        rel = np.where(ex > 0, dev / np.where(ex > 0, ex, 1.0), np.nan)
        axes[2].plot(x + off + w / 2, rel, "o", color=c, ms=4, label=f"pose {pn}")
    axes[0].set_ylabel("‖δr‖ (mm)")
    axes[1].set_ylabel("‖δα‖ (deg)")
    axes[2].set_yscale("log")
    axes[2].set_ylabel("dev α / max over poses\n‖δα‖ exact", fontsize=8)
    _plain_log_ticks(axes[2])
    axes[0].legend(fontsize=7, ncol=3)
    axes[2].legend(fontsize=7, ncol=3)
    axes[2].set_xticks(x, [table[n]["symbol"] for n in names], fontsize=7)
    axes[2].set_xlabel("error (each at its Table 1 value, alone)")
    _save(fig, path)


def convergence(path: Path, scales: np.ndarray, dev: np.ndarray, labels: list[str]) -> None:
    """Deviation of the linear model against the error scale, one series per error (colour, marker
    and line style cycle together so that 18 series stay apart), with a slope-2 guide offset above."""
    fig, ax = _pyplot().subplots(figsize=(7.5, 5))
    colours = _pyplot().rcParams["axes.prop_cycle"].by_key()["color"]
    markers, styles = "os^Dvx*P", ["-", "--", ":"]
    for k, lab in enumerate(labels):
        ax.loglog(scales, dev[:, k], marker=markers[k % len(markers)], ls=styles[(k // len(colours)) % len(styles)],
                  color=colours[k % len(colours)], ms=3, lw=1, label=lab)
    mid = len(scales) // 2
    ref = 4 * np.nanmax(dev[mid]) * (scales / scales[mid]) ** 2
    ax.loglog(scales, ref, color="0.5", lw=2, alpha=0.5, label="slope 2 (offset)")
    ax.set_xlabel("error scale s (× the Table 1 value)")
    ax.set_ylabel("max over poses ‖exact − linear‖ (mm and rad)")
    ax.legend(fontsize=6, ncol=3)
    _save(fig, path)


def bars(path: Path, labels: list[str], values: np.ndarray, ylabel: str) -> None:
    """One horizontal bar per label, the labels written level beside them."""
    fig, ax = _pyplot().subplots(figsize=(8, 1.2 + 0.35 * len(labels)))
    y = np.arange(len(labels))[::-1]
    ax.barh(y, values)
    ax.set_yticks(y, labels, fontsize=8)
    ax.set_xlabel(ylabel)
    _save(fig, path)


def sensitivity_bars(path: Path, labels: list[str], values: np.ndarray, ylabel: str, threshold: float,
                     retained: np.ndarray, paper_negligible: np.ndarray) -> None:
    """Fig. 6: an index per error type, coloured retained / negligible by this project's rule, the
    paper's negligible types hatched, and the threshold as a line."""
    fig, ax = _pyplot().subplots(figsize=(7.5, 1.5 + 0.28 * len(labels)))
    x = np.arange(len(labels))[::-1]  # the first type on top, every label written level
    colours = np.where(retained, "tab:blue", "0.7")
    bars_ = ax.barh(x, values, color=colours, edgecolor="k", linewidth=0.4)
    for b, hatched in zip(bars_, paper_negligible):
        if hatched:
            b.set_hatch("///")
    ax.axvline(threshold, color="tab:red", lw=1, ls="--")
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color="tab:blue", label="retained (this rule)"), Patch(color="0.7", label="negligible (this rule)"),
                       Patch(facecolor="white", edgecolor="k", hatch="///", label="negligible (the paper)"),
                       _pyplot().Line2D([], [], color="tab:red", ls="--", label="threshold")], fontsize=7, loc="lower right")
    ax.set_yticks(x, labels, fontsize=9)
    ax.set_ylabel("error type")
    ax.set_xlabel(ylabel)
    _save(fig, path)


def identified_deviations(path: Path, cases: dict[str, dict], unit_of: dict[str, str]) -> None:
    """Fig. 10 as deviations: identified minus recoverable, per parameter, one panel per unit and a
    row per case ({case: {"labels", "series": {name: (deviation, sigma)}}}), with ±σ bars."""
    units = sorted({u for c in cases.values() for u in (unit_of[lab] for lab in c["labels"])})
    fig, axes = _pyplot().subplots(len(cases), len(units), figsize=(5.2 * len(units), 3.6 * len(cases)), squeeze=False)
    markers = "osD^"
    for i, (case, c) in enumerate(cases.items()):
        for j, unit in enumerate(units):
            ax = axes[i, j]
            idx = [k for k, lab in enumerate(c["labels"]) if unit_of[lab] == unit]
            x = np.arange(len(idx))
            for m, (name, (dev, sig)) in enumerate(c["series"].items()):
                off = (m - (len(c["series"]) - 1) / 2) * 0.25
                ax.errorbar(x + off, np.asarray(dev)[idx], yerr=None if sig is None else np.asarray(sig)[idx],
                            fmt=markers[m % len(markers)], ms=4, capsize=2, lw=0.8, label=name)
            ax.axhline(0, color="0.6", lw=0.6)
            ax.set_xticks(x, [c["labels"][k] for k in idx], rotation=70, fontsize=7)
            ax.set_ylabel(f"identified − recoverable ({unit})")
            ax.set_title(f"{case}: {unit} errors", fontsize=9)
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    _save(fig, path)


def identified_bars(path: Path, labels: list[str], given: list[float], recoverable: list[float],
                    series: dict[str, list[float]]) -> None:
    """Fig. 10: given and recoverable against identified values, per parameter."""
    fig, ax = _pyplot().subplots(figsize=(11, 4))
    x = np.arange(len(labels))
    w = 0.8 / (2 + len(series))
    ax.bar(x - 0.4 + w / 2, given, w, label="given", color="0.75")
    ax.bar(x - 0.4 + 1.5 * w, recoverable, w, label="recoverable from these data", color="0.35")
    for k, (name, vals) in enumerate(series.items()):
        ax.bar(x - 0.4 + w * (k + 2.5), vals, w, label=name, alpha=0.8)
    ax.set_xticks(x, labels, rotation=60, fontsize=8)
    ax.set_ylabel("error (mm or deg)")
    ax.legend(fontsize=7, ncol=3)
    _save(fig, path)


@dataclass(frozen=True)
class PoseView:
    """How :func:`workspace_poses` draws a mechanism's poses: its pose columns (in the order of the
    arrays' columns), each with a symbol and a unit, and a layout.

    - ``"pairs"`` (any mechanism): one panel per entry of ``pairs``, column i against column j,
      coloured by column k where a third index is given; without ``pairs``, the columns in runs of
      one unit (position, then orientation), up to three a run: x against y, coloured by the third
      (a column alone in its unit against its neighbour).
    - ``"polar"`` (the 3-PSU&S's Fig. 8 form): column 0 as the angle (deg), column 1 as the
      radius out to ``radius_max``, coloured by column 2.
    """

    columns: tuple[str, ...]
    symbols: tuple[str, ...]
    units: tuple[str, ...]
    layout: str = "pairs"
    pairs: tuple[tuple[int, ...], ...] = ()
    radius_max: float | None = None

    @property
    def form(self) -> str:
        """`` (Fig. 8 form)`` for the polar layout (the paper's figure), else nothing: for captions."""
        return " (Fig. 8 form)" if self.layout == "polar" else ""

    def __post_init__(self):
        if not len(self.columns) == len(self.symbols) == len(self.units):
            raise ValueError("PoseView: columns, symbols and units differ in length")
        if self.layout not in ("pairs", "polar"):
            raise ValueError(f"PoseView: layout is 'pairs' or 'polar', got {self.layout!r}")
        if self.layout == "polar" and len(self.columns) != 3:
            raise ValueError("PoseView: the polar layout draws three columns (angle, radius, colour)")

    def label(self, k: int) -> str:
        return f"{self.symbols[k]} ({self.units[k]})"

    def panels(self) -> tuple[tuple[int, ...], ...]:
        """The ``pairs`` layout's panels: (x, y) or (x, y, colour) column indices."""
        if self.pairs:
            return self.pairs
        n, out, k = len(self.columns), [], 0
        while k < n:
            run = [k]
            while len(run) < 3 and run[-1] + 1 < n and self.units[run[-1] + 1] == self.units[k]:
                run.append(run[-1] + 1)
            out.append(tuple(run))
            k = run[-1] + 1
        # A column alone in its unit is drawn against its neighbour.
        return tuple(p if len(p) > 1 else (p[0], p[0] - 1 if p[0] else min(1, n - 1)) for p in out)


def _view_axes(view: PoseView):
    """(figure, axes, panels) for ``view``: one polar axis (panels None), or one axis per panel."""
    if view.layout == "polar":
        fig = _pyplot().figure(figsize=(5.2, 4.6))
        return fig, [fig.add_subplot(projection="polar")], None
    panels = view.panels()
    fig, grid = _pyplot().subplots(1, len(panels), figsize=(4.6 * len(panels), 4.2), squeeze=False)
    return fig, list(grid[0]), panels


def _set_rmax(ax, view: PoseView, rmax: float) -> None:
    """The polar axis out to the poses' largest radius, or to the view's own where that is larger."""
    ax.set_rmax(rmax if view.radius_max is None else max(view.radius_max, rmax))


def workspace_poses(path: Path, poses: dict[str, np.ndarray], view: PoseView) -> list:
    """Poses over the workspace: one marker per set of (N, C) pose coordinates (the columns of
    ``view``), drawn as ``view.layout`` says; the axes drawn."""
    markers = "os^D"
    for name, a in poses.items():
        if np.ndim(a) != 2 or np.shape(a)[1] != len(view.columns):
            raise ValueError(f"workspace_poses: {name!r} is {np.shape(a)}, not (N, {len(view.columns)}) "
                             f"({', '.join(view.columns)})")
    fig, axes, panels = _view_axes(view)
    if panels is None:
        ax = axes[0]
        for k, (name, a) in enumerate(poses.items()):
            sc = ax.scatter(np.radians(a[:, 0]), a[:, 1], c=a[:, 2], marker=markers[k % len(markers)], s=22,
                            cmap="viridis", label=name, edgecolors="k", linewidths=0.3)
        _set_rmax(ax, view, max(float(np.max(a[:, 1])) for a in poses.values()))
        fig.colorbar(sc, ax=ax, shrink=0.75, label=view.label(2))
        ax.set_title(f"poses: {view.symbols[0]} around, {view.label(1)} outwards", fontsize=9)
        if len(poses) > 1:
            ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(-0.15, -0.15))
    else:
        for ax, panel in zip(axes, panels):
            i, j = panel[:2]
            c_all = np.concatenate([a[:, panel[-1]] for a in poses.values()])
            for k, (name, a) in enumerate(poses.items()):  # one colour scale over the sets
                colour = (dict(c=a[:, panel[2]], cmap="viridis", vmin=float(np.min(c_all)), vmax=float(np.max(c_all)))
                          if len(panel) > 2 else {})
                sc = ax.scatter(a[:, i], a[:, j], marker=markers[k % len(markers)], s=22, label=name,
                                edgecolors="k", linewidths=0.3, **colour)
            if len(panel) > 2:
                fig.colorbar(sc, ax=ax, shrink=0.8, label=view.label(panel[2]))
            ax.set_xlabel(view.label(i))
            ax.set_ylabel(view.label(j))
        axes[0].set_title("poses", fontsize=9)
        if len(poses) > 1:
            axes[0].legend(fontsize=7)
    _save(fig, path)
    return axes


def normal_qq(path: Path, values: np.ndarray, label: str) -> None:
    """Normal QQ plot of normalised residuals (unit variance if the stated noise is right)."""
    from scipy.stats import norm

    v = np.sort(np.asarray(values, dtype=float).ravel())
    q = norm.ppf((np.arange(1, len(v) + 1) - 0.5) / len(v))
    fig, ax = _pyplot().subplots(figsize=(4.6, 4.2))
    ax.plot(q, v, ".", ms=3)
    lim = max(abs(q).max(), abs(v).max())
    ax.plot([-lim, lim], [-lim, lim], color="0.5", lw=0.8)
    ax.set_xlabel("normal quantile")
    ax.set_ylabel(label)
    _save(fig, path)


@dataclass(frozen=True)
class Panel:
    """One panel of :func:`error_curves`: ``series`` maps a series' name to its (P,) values per pose,
    drawn on a ``"log"`` axis (sizes: a geodesic angle, a position error) or a ``"symlog"`` one (signed
    errors); ``mask`` ((P,) bool), where given, leaves out the poses where it is False, and
    ``mask_caption`` says which are kept (under the axis label)."""

    label: str
    unit: str
    series: Mapping[str, np.ndarray]
    scale: str = "log"
    mask: np.ndarray | None = None
    mask_caption: str = ""

    def __post_init__(self):
        if self.scale not in ("log", "symlog"):
            raise ValueError(f"Panel {self.label!r}: scale is 'log' or 'symlog', got {self.scale!r}")

    @property
    def ylabel(self) -> str:
        return f"{self.label} ({self.unit})" + (f",\n{self.mask_caption}" if self.mask_caption else "")

    def values(self, name: str) -> np.ndarray:
        v = np.asarray(self.series[name], dtype=float)
        return v if self.mask is None else np.where(np.asarray(self.mask, dtype=bool), v, np.nan)


def geodesic_panel(series: Mapping[str, np.ndarray]) -> Panel:
    """The primary panel of every mechanism: the geodesic orientation error per pose (deg, log axis)."""
    return Panel("geodesic error", "deg", series, "log")


def position_panel(series: Mapping[str, np.ndarray]) -> Panel:
    """A mechanism with a position error: that of the platform origin per pose (mm, log axis)."""
    return Panel("position error", "mm", series, "log")


def _log_panel(ax, panel: Panel, styles: dict) -> None:
    shown = {name: panel.values(name) for name in panel.series}
    positive = [v[np.isfinite(v) & (v > 0)] for v in shown.values()]
    floor = min((float(np.min(v)) if len(v) else 1e-6) for v in positive)
    for name, v in shown.items():
        ax.plot(styles[name]["x"], np.maximum(v, floor / 10), **styles[name]["style"])
    g_all = np.concatenate([np.maximum(v, floor / 10) for v in shown.values()])
    g_all = g_all[np.isfinite(g_all)]
    ax.set_yscale("log")
    if len(g_all):
        ax.set_ylim(float(g_all.min()) / 2, float(g_all.max()) * 2)  # no point on the frame
    _plain_log_ticks(ax)
    ax.set_ylabel(panel.ylabel)


def _symlog_panel(ax, panel: Panel, styles: dict) -> None:
    from matplotlib.ticker import FuncFormatter

    columns = []
    for name in panel.series:
        values = panel.values(name)
        ax.plot(styles[name]["x"], values, **styles[name]["style"])
        columns.append(values)
    v = np.abs(np.concatenate(columns))
    v = v[np.isfinite(v) & (v > 0)]
    top = float(v.max()) if len(v) else 1.0
    # The linear part spans the smallest errors shown; ticks only at whole decades beyond it.
    lin = max(float(np.min(v)) if len(v) else 1e-6, top * 1e-4, 1e-9)
    lin = 10.0 ** np.floor(np.log10(lin))
    ax.set_yscale("symlog", linthresh=lin, linscale=0.5)
    # The frame a decade above the largest error, so that no "before" point sits on it; ticks
    # at 0 and at whole decades from 10x the linear part (none crowding 0), at most three a side.
    edge = 10.0 ** np.ceil(np.log10(top * 1.5))
    decades = 10.0 ** np.arange(np.floor(np.log10(lin)) + 1, np.log10(edge) + 0.5)
    step = max(1, int(np.ceil(len(decades) / 3)))
    kept = decades[::-1][::step][::-1]
    ax.set_yticks(np.concatenate([-kept[::-1], [0.0], kept]))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda t, _: "0" if t == 0 else f"{t:g}"))
    ax.yaxis.set_minor_formatter(FuncFormatter(lambda t, _: ""))
    ax.set_ylim(-edge, edge)
    ax.tick_params(axis="y", labelsize=7)
    ax.set_ylabel(panel.ylabel, fontsize=8)
    ax.axhline(0, color="0.7", lw=0.5)


def error_curves(path: Path, labels: list[str], panels: Sequence[Panel]) -> list:
    """Fig. 13 for any mechanism: one panel per :class:`Panel`, over the poses ``labels``, every
    panel with the same series (the legend on the first). A log panel (the geodesic orientation
    error first, then a position error where the mechanism has one) is twice the height of a
    symlog one (signed errors per pose coordinate, so that a small "after" is not flat at zero).
    The axes drawn, top to bottom."""
    panels = tuple(panels)
    if not panels:
        raise ValueError("error_curves: no panel")
    names = list(panels[0].series)
    for p in panels[1:]:
        if list(p.series) != names:
            raise ValueError(f"error_curves: panel {p.label!r} has series {list(p.series)}, the first {names}")
    ratios = [2.0 if p.scale == "log" else 1.2 for p in panels]
    fig, axes = _pyplot().subplots(len(panels), 1, figsize=(9, round(9.5 * sum(ratios) / 5.6, 6)), sharex=True,
                             gridspec_kw={"height_ratios": ratios}, squeeze=False)
    axes = list(axes[:, 0])
    x = np.arange(len(labels))
    markers, styles = "os^Dvx", ["-", "--", ":", "-."]
    # Many poses: markers only, since lines between unrelated poses only zig-zag.
    style = {name: {"x": x, "style": dict(marker=markers[k % len(markers)], ms=3.5, ls=styles[k % len(styles)],
                                          lw=0.8 if len(labels) <= 30 else 0, label=name, clip_on=False,
                                          zorder=3 + k)}
             for k, name in enumerate(names)}
    for ax, panel in zip(axes, panels):
        (_log_panel if panel.scale == "log" else _symlog_panel)(ax, panel, style)
    axes[0].legend(fontsize=7, ncol=3)
    if len(labels) <= 30:
        axes[-1].set_xticks(x, labels, fontsize=7)
        axes[-1].set_xlabel("pose")
    else:
        axes[-1].set_xlabel(f"pose (index, {len(labels)} poses)")
    _save(fig, path)
    return axes


def design_curves(path: Path, ns: np.ndarray, series: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                  ylabel: str, reference: float | None = None, reference_label: str = "", xlabel: str = "poses N",
                  logx: bool = False) -> None:
    """A figure against the number of poses, one line per design; a series given as (median, low,
    high) with low < high is drawn with its band (as the caption says: interquartile, or a range)."""
    fig, ax = _pyplot().subplots(figsize=(6.4, 4.2))
    markers, styles = "os^Dvx*", ["-", "--", ":", "-."]
    n = len(series)
    for k, (name, (mid, lo, hi)) in enumerate(series.items()):
        ok = np.isfinite(mid)
        # Series that coincide stay visible: each its own marker and line style, the earlier ones
        # larger and open beneath the later ones, and a slight sideways offset (2% of a step).
        shift = 0.02 * (k - (n - 1) / 2)
        xs = ns[ok] * (1 + shift) if logx else ns[ok] + shift * (np.ptp(ns) / max(len(ns) - 1, 1))
        line, = ax.plot(xs, mid[ok], marker=markers[k % len(markers)], ms=4 + 2.5 * (n - 1 - k) / max(n - 1, 1),
                        ls=styles[k % len(styles)], lw=1.2, label=name, mfc="none" if k % 2 == 0 else None,
                        zorder=2 + k)
        if np.any(hi[ok] > lo[ok]):
            ax.fill_between(xs, lo[ok], hi[ok], color=line.get_color(), alpha=0.15)
    if reference is not None:
        ax.axhline(reference, color="0.4", lw=0.8, ls="--", label=reference_label)
    ax.set_yscale("log")
    _plain_log_ticks(ax)
    if logx:
        ax.set_xscale("log")
        ax.set_xticks(ns, [f"{v:g}" for v in ns])
        ax.xaxis.set_minor_formatter(_pyplot().NullFormatter())
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    # Below the axes, so that no label covers a line; one column when the labels are long.
    long = max((len(t) for t in ax.get_legend_handles_labels()[1]), default=0) > 30
    ax.legend(fontsize=7, ncol=1 if long else 2, loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)
    fig.set_size_inches(6.4, 4.2 + 0.18 * (n + 1) * (1 if long else 0.5))
    _save(fig, path)


def contour_drawable(ratio: np.ndarray, level: float) -> bool:
    """Whether :func:`ratio_map` can draw the ``level`` contour: a grid of at least 2 x 2 whose
    values lie on both sides of it."""
    r = np.where(np.isfinite(ratio), ratio, np.nan)
    return bool(min(r.shape) >= 2 and np.any(np.isfinite(r)) and np.nanmin(r) < level < np.nanmax(r))


def ratio_map(path: Path, x: np.ndarray, y: np.ndarray, ratio: np.ndarray, level: float, xlabel: str,
              ylabel: str) -> None:
    """A map of ``ratio`` (len(y), len(x)), colour on a log scale, each cell's value written in it,
    the cells above ``level`` outlined, and the ``level`` contour where :func:`contour_drawable`."""
    from matplotlib.patches import Rectangle

    fig, ax = _pyplot().subplots(figsize=(6.4, 4.2))
    r = np.where(np.isfinite(ratio), ratio, np.nan)
    mesh = ax.pcolormesh(np.arange(len(x) + 1), np.arange(len(y) + 1), np.log10(r), cmap="coolwarm", shading="flat")
    fig.colorbar(mesh, ax=ax, label="log10 of the ratio")
    for i, j in zip(*np.nonzero(np.nan_to_num(r, nan=-np.inf) > level)):
        ax.add_patch(Rectangle((j + 0.04, i + 0.04), 0.92, 0.92, fill=False, edgecolor="k", lw=2))
    if contour_drawable(r, level):
        ax.contour(np.arange(len(x)) + 0.5, np.arange(len(y)) + 0.5, r, levels=[level], colors="k", linewidths=1.2,
                   linestyles="--")
    for i in range(len(y)):
        for j in range(len(x)):
            if np.isfinite(r[i, j]):
                ax.text(j + 0.5, i + 0.5, f"{r[i, j]:.2g}", ha="center", va="center", fontsize=8)
    ax.set_xticks(np.arange(len(x)) + 0.5, [f"{v:g}" for v in x])
    ax.set_yticks(np.arange(len(y)) + 0.5, [f"{v:g}" for v in y])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    _save(fig, path)


def workspace_values(path: Path, poses: np.ndarray, values: np.ndarray, view: PoseView, label: str) -> list:
    """Poses over the workspace coloured by a value per pose (for example a predicted error):
    the first panel of ``view``'s layout (polar: column 0 around, column 1 outwards), colour =
    ``values`` on one scale; the axes drawn."""
    a, v = np.asarray(poses, dtype=float), np.asarray(values, dtype=float)
    if np.ndim(a) != 2 or np.shape(a)[1] != len(view.columns) or len(v) != len(a):
        raise ValueError(f"workspace_values: poses {np.shape(a)} and values {np.shape(v)} do not match "
                         f"(N, {len(view.columns)}) and (N,)")
    fig, axes, panels = _view_axes(view)
    if panels is None:
        ax = axes[0]
        sc = ax.scatter(np.radians(a[:, 0]), a[:, 1], c=v, s=22, cmap="viridis", edgecolors="k", linewidths=0.3)
        _set_rmax(ax, view, float(np.max(a[:, 1])))
        ax.set_title(f"{view.symbols[0]} around, {view.label(1)} outwards", fontsize=9)
        fig.colorbar(sc, ax=ax, shrink=0.75, label=label)
    else:
        for ax, panel in zip(axes, panels):
            i, j = panel[:2]
            sc = ax.scatter(a[:, i], a[:, j], c=v, s=22, cmap="viridis", vmin=float(v.min()), vmax=float(v.max()),
                            edgecolors="k", linewidths=0.3)
            ax.set_xlabel(view.label(i))
            ax.set_ylabel(view.label(j))
        fig.colorbar(sc, ax=axes[-1], shrink=0.8, label=label)
    _save(fig, path)
    return axes
