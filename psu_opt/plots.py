"""All plotting lives here: the only module that imports matplotlib."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def condition_maps(path: Path, psi_deg: np.ndarray, theta_deg: np.ndarray, phi_deg: np.ndarray,
                   cond: np.ndarray) -> None:
    """One polar map of cond(Jx) over (psi, theta) per torsion slice; cond is (psi, theta, phi)."""
    n = len(phi_deg)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.8), subplot_kw={"projection": "polar"})
    axes = np.atleast_1d(axes)
    vmax = np.nanpercentile(cond, 99)
    P, T = np.meshgrid(np.radians(psi_deg), theta_deg, indexing="ij")
    for k, ax in enumerate(axes):
        m = ax.pcolormesh(P, T, cond[:, :, k], shading="auto", vmin=np.nanmin(cond), vmax=vmax, cmap="viridis")
        ax.set_title(f"phi = {phi_deg[k]:.0f} deg", fontsize=9)
        ax.set_yticklabels([])
    fig.colorbar(m, ax=list(axes), shrink=0.8, label="cond(Jx), angular columns scaled by a")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def histogram(path: Path, values: np.ndarray, xlabel: str, title: str, log: bool = False,
              overlay: np.ndarray | None = None, labels: tuple[str, str] = ("", "")) -> None:
    fig, ax = plt.subplots(figsize=(6, 3.6))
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
    linear hatched in the same colour), and below, their deviation relative to the exact error on a
    log axis: the 1e-4 to 1e-2 that equal bars cannot show."""
    names = list(table)
    x = np.arange(len(names))
    fig, axes = plt.subplots(3, 1, figsize=(10, 8.5), sharex=True)
    w = 0.8 / (2 * len(pose_names))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, pn in enumerate(pose_names):
        c = colours[k % len(colours)]
        off = (2 * k - len(pose_names)) * w
        for key_e, key_l, ax in (("dr_exact_mm", "dr_linear_mm", axes[0]), ("dalpha_exact_deg", "dalpha_linear_deg", axes[1])):
            ex = np.array([table[n][key_e][k] for n in names])
            li = np.array([table[n][key_l][k] for n in names])
            ax.bar(x + off, ex, w, color=c, label=f"exact, pose {pn}")
            ax.bar(x + off + w, li, w, color="white", edgecolor=c, hatch="///", label=f"linear, pose {pn}")
        ex = np.array([table[n]["dalpha_exact_deg"][k] for n in names])
        dev = np.array([table[n]["dev_alpha_deg"][k] for n in names])
        rel = np.where(ex > 0, dev / np.where(ex > 0, ex, 1.0), np.nan)
        axes[2].plot(x + off + w / 2, rel, "o", color=c, ms=4, label=f"pose {pn}")
    axes[0].set_ylabel("‖δr‖ (mm)")
    axes[1].set_ylabel("‖δα‖ (deg)")
    axes[2].set_yscale("log")
    axes[2].set_ylabel("dev α / ‖δα‖ exact")
    axes[0].legend(fontsize=7, ncol=3)
    axes[2].legend(fontsize=7, ncol=3)
    axes[2].set_xticks(x, [table[n]["symbol"] for n in names], rotation=60, fontsize=8)
    axes[2].set_xlabel("error (each at its Table 1 value, alone)")
    _save(fig, path)


def convergence(path: Path, scales: np.ndarray, dev: np.ndarray, labels: list[str]) -> None:
    """Deviation of the linear model against the error scale, one series per error (colour, marker
    and line style cycle together so that 18 series stay apart), with a slope-2 guide offset above."""
    fig, ax = plt.subplots(figsize=(7.5, 5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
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
    fig, ax = plt.subplots(figsize=(9, 3.8))
    ax.bar(np.arange(len(labels)), values)
    ax.set_xticks(np.arange(len(labels)), labels, rotation=60, fontsize=8)
    ax.set_ylabel(ylabel)
    _save(fig, path)


def sensitivity_bars(path: Path, labels: list[str], values: np.ndarray, ylabel: str, threshold: float,
                     retained: np.ndarray, paper_negligible: np.ndarray) -> None:
    """Fig. 6: an index per error type, coloured retained / negligible by this project's rule, the
    paper's negligible types hatched, and the threshold as a line."""
    fig, ax = plt.subplots(figsize=(9, 4.0))
    x = np.arange(len(labels))
    colours = np.where(retained, "tab:blue", "0.7")
    bars_ = ax.bar(x, values, color=colours, edgecolor="k", linewidth=0.4)
    for b, hatched in zip(bars_, paper_negligible):
        if hatched:
            b.set_hatch("///")
    ax.axhline(threshold, color="tab:red", lw=1, ls="--")
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color="tab:blue", label="retained (this rule)"), Patch(color="0.7", label="negligible (this rule)"),
                       Patch(facecolor="white", edgecolor="k", hatch="///", label="negligible (the paper)"),
                       plt.Line2D([], [], color="tab:red", ls="--", label="threshold")], fontsize=7)
    ax.set_xticks(x, labels, rotation=60, fontsize=8)
    ax.set_xlabel("error type")
    ax.set_ylabel(ylabel)
    _save(fig, path)


def identified_deviations(path: Path, cases: dict[str, dict], unit_of: dict[str, str]) -> None:
    """Fig. 10 as deviations: identified minus recoverable, per parameter, one panel per unit and a
    row per case ({case: {"labels", "series": {name: (deviation, sigma)}}}), with ±σ bars."""
    units = sorted({u for c in cases.values() for u in (unit_of[lab] for lab in c["labels"])})
    fig, axes = plt.subplots(len(cases), len(units), figsize=(5.2 * len(units), 3.6 * len(cases)), squeeze=False)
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
    fig, ax = plt.subplots(figsize=(11, 4))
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


def workspace_poses(path: Path, poses_deg: dict[str, np.ndarray], theta_max_deg: float) -> None:
    """Poses over the workspace, like the paper's Fig. 8: tilt direction psi (angle) and tilt
    theta (radius), coloured by torsion phi; one marker per set of (N, 3) angles in deg."""
    fig = plt.figure(figsize=(5.2, 4.6))
    ax = fig.add_subplot(projection="polar")
    markers = "os^D"
    for k, (name, a) in enumerate(poses_deg.items()):
        sc = ax.scatter(np.radians(a[:, 0]), a[:, 1], c=a[:, 2], marker=markers[k % len(markers)], s=22,
                        cmap="viridis", label=name, edgecolors="k", linewidths=0.3)
    ax.set_rmax(max(theta_max_deg, max(float(np.max(a[:, 1])) for a in poses_deg.values())))
    fig.colorbar(sc, ax=ax, shrink=0.75, label="φ (deg)")
    ax.set_title("poses: ψ around, θ (deg) outwards", fontsize=9)
    if len(poses_deg) > 1:
        ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(-0.15, -0.15))
    _save(fig, path)


def normal_qq(path: Path, values: np.ndarray, label: str) -> None:
    """Normal QQ plot of normalised residuals (unit variance if the stated noise is right)."""
    from scipy.stats import norm

    v = np.sort(np.asarray(values, dtype=float).ravel())
    q = norm.ppf((np.arange(1, len(v) + 1) - 0.5) / len(v))
    fig, ax = plt.subplots(figsize=(4.6, 4.2))
    ax.plot(q, v, ".", ms=3)
    lim = max(abs(q).max(), abs(v).max())
    ax.plot([-lim, lim], [-lim, lim], color="0.5", lw=0.8)
    ax.set_xlabel("normal quantile")
    ax.set_ylabel(label)
    _save(fig, path)


def error_curves(path: Path, labels: list[str], series: dict[str, np.ndarray], geodesic: dict[str, np.ndarray],
                 theta_deg: np.ndarray | None = None, psi_min_tilt_deg: float = 5.0) -> None:
    """Fig. 13: the geodesic angle per pose (the primary panel, log axis), then dpsi, dtheta, dphi
    (symmetric log axes, so that a small "after" is not flat at zero); dpsi only where the tilt
    ``theta_deg`` is at least ``psi_min_tilt_deg`` (below it psi is ill-defined)."""
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True, gridspec_kw={"height_ratios": [2, 1, 1, 1]})
    x = np.arange(len(labels))
    markers = "os^Dvx"
    floor = min(float(np.min(g[g > 0])) if np.any(g > 0) else 1e-6 for g in geodesic.values())
    for k, (name, err) in enumerate(series.items()):
        # Many poses: markers only, since lines between unrelated poses only zig-zag.
        style = dict(marker=markers[k % len(markers)], ms=3, lw=0.8 if len(labels) <= 30 else 0, label=name)
        axes[0].plot(x, np.maximum(geodesic[name], floor / 10), **style)
        psi = err[:, 0] if theta_deg is None else np.where(theta_deg >= psi_min_tilt_deg, err[:, 0], np.nan)
        for j, values in enumerate((psi, err[:, 1], err[:, 2]), start=1):
            axes[j].plot(x, values, **style)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("geodesic error (deg)")
    axes[0].legend(fontsize=7, ncol=3)
    small = max(floor, 1e-6)
    psi_label = "Δψ (deg)" if theta_deg is None else f"Δψ (deg), θ ≥ {psi_min_tilt_deg:g}°"
    for ax, lab in zip(axes[1:], [psi_label, "Δθ (deg)", "Δφ (deg)"]):
        ax.set_yscale("symlog", linthresh=small)
        ax.set_ylabel(lab, fontsize=8)
        ax.axhline(0, color="0.7", lw=0.5)
    if len(labels) <= 30:
        axes[3].set_xticks(x, labels, fontsize=7)
        axes[3].set_xlabel("pose")
    else:
        axes[3].set_xlabel(f"pose (index, {len(labels)} poses)")
    _save(fig, path)


def design_curves(path: Path, ns: np.ndarray, series: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                  ylabel: str, reference: float | None = None, reference_label: str = "", xlabel: str = "poses N",
                  logx: bool = False) -> None:
    """A figure against the number of poses, one line per design; a series given as (median, low,
    high) with low < high is drawn with its band (random designs: the interquartile range)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    markers = "os^Dvx*"
    for k, (name, (mid, lo, hi)) in enumerate(series.items()):
        ok = np.isfinite(mid)
        line, = ax.plot(ns[ok], mid[ok], marker=markers[k % len(markers)], ms=4, lw=1.2, label=name)
        if np.any(hi[ok] > lo[ok]):
            ax.fill_between(ns[ok], lo[ok], hi[ok], color=line.get_color(), alpha=0.2)
    if reference is not None:
        ax.axhline(reference, color="0.4", lw=0.8, ls="--", label=reference_label)
    ax.set_yscale("log")
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7, ncol=2)
    _save(fig, path)


def ratio_map(path: Path, x: np.ndarray, y: np.ndarray, ratio: np.ndarray, level: float, xlabel: str,
              ylabel: str) -> None:
    """A map of ``ratio`` (len(y), len(x)) on log axes, with its ``level`` contour and each cell's value."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    r = np.where(np.isfinite(ratio), ratio, np.nan)
    mesh = ax.pcolormesh(np.arange(len(x) + 1), np.arange(len(y) + 1), np.log10(r), cmap="coolwarm", shading="flat")
    fig.colorbar(mesh, ax=ax, label="log10 of the ratio")
    if min(r.shape) >= 2 and np.nanmin(r) < level < np.nanmax(r):
        ax.contour(np.arange(len(x)) + 0.5, np.arange(len(y)) + 0.5, r, levels=[level], colors="k", linewidths=1.2)
    for i in range(len(y)):
        for j in range(len(x)):
            if np.isfinite(r[i, j]):
                ax.text(j + 0.5, i + 0.5, f"{r[i, j]:.2g}", ha="center", va="center", fontsize=8)
    ax.set_xticks(np.arange(len(x)) + 0.5, [f"{v:g}" for v in x])
    ax.set_yticks(np.arange(len(y)) + 0.5, [f"{v:g}" for v in y])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    _save(fig, path)
