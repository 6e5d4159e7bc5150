"""Figures of the leaderboard and of ``reproduce``: matplotlib's object API, no pyplot.

Every function builds a :class:`matplotlib.figure.Figure` directly (rendered by Agg when
saved as PNG), so nothing touches pyplot's global state or needs a display, and the
functions are safe in worker processes and tests. Inputs are plain data: leaderboard
summary entries (:func:`apc_env.app.results.summarize`) or recorded episodes (the
``record`` dicts of :func:`apc_env.evaluation.evaluate`, time on axis 0, per-turbine
arrays (T, N)).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, NullFormatter

from ..safeio import atomic_output

__all__ = [
    "leaderboard_overview",
    "leaderboard_scenario_bars",
    "paper_fig_overview",
    "paper_fig_power",
    "paper_fig_thrust",
    "pareto_plot",
]

_DPI = 130
_SAT_COLOR = "tab:red"
_LINE_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:gray", "tab:olive", "tab:cyan", "tab:red")


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    with atomic_output(path) as tmp:  # whole or not at all; the format named, the temporary file has no suffix
        fig.savefig(tmp, dpi=_DPI, format=path.suffix.lstrip(".") or "png")
    return path


def _err(values: Sequence[float]) -> np.ndarray:
    """Error bar half-lengths: NaN (a single seed) drawn as no bar."""
    return np.nan_to_num(np.asarray(values, dtype=float), nan=0.0)


# --------------------------------------------------------------------------- leaderboard


_PANELS = (("score", 1.0, "score (ccl_tcl = 100)"), ("tracking_rmse_w", 1e-3, "tracking RMSE (kW)"),
           ("thrust_spread_kn", 1.0, "thrust spread (kN)"), ("thrust_del_kn", 1.0, "thrust DEL (kN)"))


def leaderboard_scenario_bars(entries: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """Score, tracking RMSE, thrust spread and DEL per policy in one scenario, 95 % CIs as error bars.

    Horizontal bars, the policies named once on the shared axis (a fixed layout: the leaderboard
    draws one per scenario, and a constrained layout of four rotated name axes cost most of its
    tables phase)."""
    if not entries:
        raise ValueError("entries: nothing to plot")
    scenario = entries[0]["scenario"]
    names = [e["policy"] for e in entries]
    y = np.arange(len(names))[::-1]
    colors = [_LINE_COLORS[i % len(_LINE_COLORS)] for i in range(len(names))]
    height = 1.3 + 0.24 * len(names)
    fig = Figure(figsize=(12.0, height))
    fig.subplots_adjust(left=0.17, right=0.99, bottom=0.55 / height * 1.6, top=1.0 - 0.55 / height, wspace=0.08)
    for ax, (key, scale, label) in zip(fig.subplots(1, len(_PANELS), sharey=True), _PANELS):
        mean = np.array([e[f"{key}_mean"] for e in entries], dtype=float) * scale
        ci = _err([e[f"{key}_ci"] for e in entries]) * scale
        ax.barh(y, mean, xerr=ci, color=colors, capsize=3, edgecolor="black", linewidth=0.5)
        ax.set_yticks(y, names, fontsize="small")
        ax.set_xlabel(label, fontsize="small")
        ax.grid(axis="x", alpha=0.3)
        finite = mean[np.isfinite(mean)]
        if key != "score" and finite.size and finite.min() > 0 and finite.max() / finite.min() > 30:
            ax.set_xscale("log")
            ax.set_xlabel(label + ", log scale", fontsize="small")
    n = sorted({int(e["n_seeds"]) for e in entries})
    seeds = f"{n[0]}" if len(n) == 1 else f"{n[0]}-{n[-1]}"
    tier = entries[0].get("tier")
    fig.suptitle(f"{scenario}{f' (tier {tier})' if tier else ''}: mean over {seeds} seeds, error bars 95 % CI")
    return _save(fig, path)


def leaderboard_overview(summary: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """The primary score of every policy in every scenario, bars grouped by scenario, 95 % CIs."""
    if not summary:
        raise ValueError("summary: nothing to plot")
    scenarios = list(dict.fromkeys(e["scenario"] for e in summary))
    policies = list(dict.fromkeys(e["policy"] for e in summary))
    table = {(e["scenario"], e["policy"]): e for e in summary}
    width = 0.8 / len(policies)
    x = np.arange(len(scenarios))
    fig = Figure(figsize=(max(8.0, 1.0 * len(scenarios) + 2), 4.5), layout="constrained")
    ax = fig.subplots()
    for j, p in enumerate(policies):
        es = [table.get((sc, p)) for sc in scenarios]
        mean = np.array([e["score_mean"] if e else math.nan for e in es], dtype=float)
        ci = _err([e["score_ci"] if e else math.nan for e in es])
        ax.bar(x + (j - (len(policies) - 1) / 2) * width, np.maximum(mean, -50.0), width, yerr=ci, capsize=2,
               label=p, color=_LINE_COLORS[j % len(_LINE_COLORS)], edgecolor="black", linewidth=0.4)
    ax.axhline(100.0, color="black", linewidth=0.8, linestyle="--")
    ax.set_ylabel("score (ccl_tcl = 100; bars cut at -50)")
    ax.grid(axis="y", alpha=0.3)
    ax.set_xticks(x, scenarios, rotation=30, ha="right", fontsize="small")
    fig.legend(*ax.get_legend_handles_labels(), ncols=min(len(policies), 7), fontsize="small", loc="outside lower center")
    fig.suptitle("apc-bench leaderboard: the primary score, mean over seeds, error bars 95 % CI")
    return _save(fig, path)


def pareto_plot(points: Sequence[Mapping[str, Any]], path: str | Path, title: str,
                privileged: Sequence[str] = ()) -> Path:
    """The benchmark's two axes: tracking RMSE (kW, log scale) against thrust spread (kN), one point per
    policy (:func:`apc_env.app.results.pareto_points`), the Pareto front (the policies no other beats
    on both) marked and joined; privileged policies hollow."""
    if not points:
        raise ValueError("points: nothing to plot")
    fig = Figure(figsize=(7.5, 5.4), dpi=_DPI, layout="constrained")
    ax = fig.subplots()
    front = sorted((p for p in points if p["front"]), key=lambda p: p["x"])
    if front:
        xs = [p["x"] * 1e-3 for p in front]
        ys = [p["y"] for p in front]
        ax.step(xs, ys, where="post", color="tab:green", linewidth=1.2, alpha=0.7, zorder=1, label="Pareto front")
    for p in points:
        hollow = p["policy"] in privileged
        color = "tab:green" if p["front"] else "tab:gray"
        ax.scatter(p["x"] * 1e-3, p["y"], s=70 if p["front"] else 40, zorder=3, marker="o",
                   facecolors="white" if hollow else color, edgecolors=color, linewidths=1.5)
    ax.set_xscale("log")
    ax.margins(x=0.08, y=0.08)
    plain = FuncFormatter(lambda v, _: f"{v:g}")
    ax.xaxis.set_major_formatter(plain)
    lo, hi = ax.get_xlim()
    ax.xaxis.set_minor_formatter(plain if hi / lo < 30 else NullFormatter())  # minor labels only where they fit
    ax.tick_params(axis="x", which="both", labelsize="small")
    ax.set_xlabel("tracking RMSE (kW, log scale; lower is better)")
    ax.set_ylabel("thrust spread (kN; lower is better)")
    ax.grid(alpha=0.3, which="both")
    _label_points(ax, points, privileged)
    handles = [Line2D([], [], color="tab:green", marker="o", linestyle="-", label="on the Pareto front"),
               Line2D([], [], color="tab:gray", marker="o", linestyle="", label="beaten on both axes by another"),
               Line2D([], [], color="tab:gray", marker="o", markerfacecolor="white", linestyle="",
                      label="privileged (ranked apart)")]
    fig.legend(handles=handles, fontsize="small", loc="outside lower center", ncols=3)
    ax.set_title(title, fontsize="medium")
    return _save(fig, path)


def _label_points(ax, points: Sequence[Mapping[str, Any]], privileged: Sequence[str]) -> None:
    """Name each point beside it, moving a label down (in display units) until it overlaps no other."""
    ax.figure.canvas.draw()  # fixes the limits, so that data map to display coordinates
    to_pt = 72.0 / ax.figure.dpi
    right_edge = ax.bbox.x1 * to_pt
    placed: list[tuple[float, float, float, float]] = []
    for p in sorted(points, key=lambda p: (-p["y"], p["x"])):
        label = p["policy"] + (" (privileged)" if p["policy"] in privileged else "")
        x, y = ax.transData.transform((p["x"] * 1e-3, p["y"])) * to_pt  # points
        width, height = 4.3 * len(label), 8.5  # an x-small label, in points
        right = x + 5 + width < right_edge
        x0 = x + 5 if right else x - 5 - width
        y0 = y + 1
        while any(x0 < b[2] and b[0] < x0 + width and y0 < b[3] and b[1] < y0 + height for b in placed):
            y0 -= height
        placed.append((x0, y0, x0 + width, y0 + height))
        ax.annotate(label, (p["x"] * 1e-3, p["y"]), xytext=(x0 - x if right else x0 + width - x, y0 - y),
                    textcoords="offset points", fontsize="x-small", ha="left" if right else "right", va="bottom",
                    color="black" if p["front"] else "0.35",
                    arrowprops=None if y0 > y - 2 else {"arrowstyle": "-", "color": "0.7", "linewidth": 0.5})


# --------------------------------------------------------------------------- paper figures


def _shade(ax, t: np.ndarray, mask: np.ndarray, label: str | None = None) -> None:
    """Shade the time intervals where ``mask`` is true over the full height of ``ax``."""
    if np.any(mask):
        ax.fill_between(t, 0, 1, where=mask, transform=ax.get_xaxis_transform(), color=_SAT_COLOR,
                        alpha=0.18, linewidth=0, label=label)


def _mark_start(ax, start_s: float | None) -> None:
    if start_s is not None:
        ax.axvline(start_s, color="0.5", linestyle=":", linewidth=0.8)


def paper_fig_overview(
    records: Sequence[Mapping[str, np.ndarray]],
    setting_labels: Sequence[str],
    turbines: Sequence[int],
    turbine_labels: Sequence[str],
    path: str | Path,
    title: str,
    signal_start_s: float | None = None,
) -> Path:
    """The paper's Fig. 2: generator torque, pitch, thrust of some turbines and farm power vs reference.

    One column per record (setting), rows: torque (kN m), pitch (deg), thrust (kN), farm
    power and reference (MW).
    """
    fig = Figure(figsize=(5.2 * len(records), 9.0), layout="constrained")
    axes = np.asarray(fig.subplots(4, len(records), sharex=True, squeeze=False))
    for c, (rec, setting) in enumerate(zip(records, setting_labels)):
        t = rec["time_s"]
        for r, (key, scale, label) in enumerate((
            ("gen_torque_nm", 1e-3, "generator torque (kN m)"),
            ("pitch_deg", 1.0, "pitch angle (deg)"),
            ("thrust_n", 1e-3, "thrust force (kN)"),
        )):
            ax = axes[r, c]
            for j, (i, lab) in enumerate(zip(turbines, turbine_labels)):
                ax.plot(t, rec[key][:, i] * scale, color=_LINE_COLORS[j % len(_LINE_COLORS)], linewidth=0.9, label=lab)
            ax.set_ylabel(label)
            _mark_start(ax, signal_start_s)
            ax.grid(alpha=0.3)
        ax = axes[3, c]
        ax.plot(t, rec["farm_reference_w"] / 1e6, color="black", linestyle="--", linewidth=1.0, label="reference")
        ax.plot(t, rec["farm_power_w"] / 1e6, color="tab:red", linewidth=0.9, label="farm power")
        ax.set_ylabel("farm power (MW)")
        ax.set_xlabel("time (s)")
        _mark_start(ax, signal_start_s)
        ax.grid(alpha=0.3)
        axes[0, c].set_title(setting, fontsize="medium")
        if c == 0:
            axes[0, c].legend(fontsize="small", loc="best")
            ax.legend(fontsize="small", loc="best")
    fig.suptitle(title)
    return _save(fig, path)


def paper_fig_power(
    records: Sequence[Mapping[str, np.ndarray]],
    setting_labels: Sequence[str],
    turbines: Sequence[int],
    turbine_labels: Sequence[str],
    path: str | Path,
    title: str,
    signal_start_s: float | None = None,
) -> Path:
    """The paper's Figs. 3 and 4: each turbine's power, demand and available power, saturation shaded.

    One row per record (setting 1 upper, setting 2 lower), one column per turbine.
    """
    fig = Figure(figsize=(4.3 * len(turbines), 3.2 * len(records) + 0.6), layout="constrained")
    axes = np.asarray(fig.subplots(len(records), len(turbines), sharex=True, sharey=True, squeeze=False))
    for r, (rec, setting) in enumerate(zip(records, setting_labels)):
        t = rec["time_s"]
        for c, (i, lab) in enumerate(zip(turbines, turbine_labels)):
            ax = axes[r, c]
            _shade(ax, t, rec["saturated"][:, i], label="saturated")
            ax.plot(t, rec["available_power_w"][:, i] / 1e6, color="black", linestyle="--", linewidth=0.9,
                    label="available (estimated)")
            ax.plot(t, rec["power_demand_w"][:, i] / 1e6, color="tab:green", linewidth=0.7, alpha=0.8, label="demand")
            ax.plot(t, rec["power_w"][:, i] / 1e6, color="tab:blue", linewidth=0.9, label="power")
            _mark_start(ax, signal_start_s)
            ax.grid(alpha=0.3)
            ax.set_title(f"{setting}: {lab}", fontsize="medium")
            if c == 0:
                ax.set_ylabel("power (MW)")
            if r == len(records) - 1:
                ax.set_xlabel("time (s)")
    handles: dict[str, Any] = {}
    for ax in axes.flat:  # a legend with every kind of line, even if only some panels saturate
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles.keys()), fontsize="small", loc="outside lower center",
               ncols=len(handles))
    fig.suptitle(title)
    return _save(fig, path)


def paper_fig_thrust(
    records: Sequence[Mapping[str, np.ndarray]],
    setting_labels: Sequence[str],
    turbines: Sequence[int],
    turbine_labels: Sequence[str],
    path: str | Path,
    title: str,
    signal_start_s: float | None = None,
) -> Path:
    """The paper's Fig. 5: thrust forces of some turbines per setting, their saturation shaded."""
    fig = Figure(figsize=(10.0, 3.0 * len(records) + 0.6), layout="constrained")
    axes = np.asarray(fig.subplots(len(records), 1, sharex=True, sharey=True, squeeze=False))[:, 0]
    for ax, rec, setting in zip(axes, records, setting_labels):
        t = rec["time_s"]
        _shade(ax, t, rec["saturated"][:, list(turbines)].any(axis=1), label="a plotted turbine saturated")
        for j, (i, lab) in enumerate(zip(turbines, turbine_labels)):
            ax.plot(t, rec["thrust_n"][:, i] / 1e3, color=_LINE_COLORS[j % len(_LINE_COLORS)], linewidth=0.9, label=lab)
        _mark_start(ax, signal_start_s)
        ax.set_ylabel("thrust force (kN)")
        ax.set_title(setting, fontsize="medium")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small", loc="best")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    return _save(fig, path)
