"""The paper's results from our simulator: figures, saturation pattern and RMS tracking errors.

Gonzalez Silva, Doekemeijer, Ferrari and van Wingerden, "Active Power Control of Waked Wind
Farms: Compensation of Turbine Saturation and Thrust Force Balance", ECC 2021, section IV-B,
simulated the 3 x 3 farm in LES with two farm controllers: *setting case 1*, the
compensation loop only (our baseline ``ccl``), and *setting case 2*, compensation plus
thrust balance (``ccl_tcl``). :func:`run_reproduce` runs both settings on the four paper
scenarios through :func:`~apc_env.evaluation.evaluate` (recording every step) and writes:

- ``fig2_paper_13.png``: generator torque, pitch angles, thrust forces and farm power vs
  reference at 13 m/s, both settings, the first column of turbines (0, 3, 6: rows 1 to 3);
- ``fig3_paper_12.75_power.png`` and ``fig4_paper_12.25_power.png``: each first-column
  turbine's power, demand and (dashed) estimated available power, setting 1 upper and
  setting 2 lower, saturated intervals shaded;
- ``fig5_paper_12.25_thrust.png``: first-column thrust forces at 12.25 m/s, both settings;
- ``saturation.md``: which rows saturate in each scenario and setting, beside the paper's
  statements (see :func:`row_saturation_fraction` and :func:`summarize_rows`);
- ``rmse.md``: our tracking RMSE and thrust spread per scenario and setting, beside the
  paper's LES values (captions of its Figs. 2 and 5).

The tables use every seed (default 0 to 4: the turbulence that wakes add is seeded even in
the paper's steady inflow); the figures show one seed (the first).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .specs import evaluate
from .leaderboard import PAPER_SCENARIOS
from ..safeio import write_atomic
from ..scenario import load_scenario

__all__ = [
    "DEFAULT_SEEDS",
    "MIN_ROW_FRACTION",
    "PAPER_RMSE_W",
    "PAPER_SATURATED_ROWS",
    "SETTINGS",
    "WINDOW_S",
    "rmse_markdown",
    "row_saturation_fraction",
    "run_reproduce",
    "saturation_markdown",
    "summarize_rows",
]

SETTINGS: tuple[tuple[int, str, str], ...] = ((1, "ccl", "CCL"), (2, "ccl_tcl", "CCL + TCL"))
"""(setting case, baseline, short description) of the paper's two settings."""

DEFAULT_SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)
"""Seeds behind the tables; the figures show the first."""

WINDOW_S: tuple[float, float] = (300.0, 1000.0)
"""The paper's window: its RMS errors are "in the period of 300 s to 1000 s"."""

MIN_ROW_FRACTION = 0.01
"""A row saturates in a seed if a turbine of it is saturated during at least this fraction
of the window (1 %, 7 s of 700 s): a few isolated steps are not what the paper calls
saturation. The table gives the fractions, so any other threshold can be read off it."""

PAPER_SATURATED_ROWS: dict[tuple[str, str], tuple[int, ...]] = {
    ("paper_14", "ccl"): (), ("paper_14", "ccl_tcl"): (),
    ("paper_13", "ccl"): (), ("paper_13", "ccl_tcl"): (),
    ("paper_12.75", "ccl"): (3,), ("paper_12.75", "ccl_tcl"): (),
    ("paper_12.25", "ccl"): (2, 3), ("paper_12.25", "ccl_tcl"): (3,),
}
"""Rows (1 = upstream) that saturate in the paper's LES, section IV-B: none at 13 and 14 m/s
in either setting; at 12.75 m/s the third row with CCL only and none with CCL + TCL; at
12.25 m/s the second and third rows with CCL only and the third with CCL + TCL."""

PAPER_RMSE_W: dict[tuple[str, str], float] = {
    ("paper_13", "ccl"): 3524.9, ("paper_13", "ccl_tcl"): 3533.7,
    ("paper_12.25", "ccl"): 6678.9, ("paper_12.25", "ccl_tcl"): 5197.7,
}
"""The paper's RMS power-tracking errors over 300 to 1000 s (captions of Figs. 2 and 5), W."""


# --------------------------------------------------------------------------- saturation table


def row_saturation_fraction(
    saturated: np.ndarray,
    time_s: np.ndarray,
    n_cols: int,
    window_s: tuple[float, float] = WINDOW_S,
) -> np.ndarray:
    """Fraction of the window's steps in which each row has at least one saturated turbine.

    ``saturated`` (T, N) bool, ``time_s`` (T,); turbine i is in row i // n_cols (the
    numbering of docs/results.md). The window is inclusive at both ends (1e-9 s tolerance). Returns (rows,).
    """
    sat = np.asarray(saturated, dtype=bool)
    t = np.asarray(time_s, dtype=float)
    if sat.ndim != 2 or t.shape != sat.shape[:1]:
        raise ValueError(f"saturated (T, N) and time_s (T,) do not match: {sat.shape} and {t.shape}")
    n = sat.shape[1]
    if n_cols < 1 or n % n_cols:
        raise ValueError(f"n_cols: {n} turbines do not fill rows of {n_cols}")
    lo, hi = window_s
    mask = (t >= lo - 1e-9) & (t <= hi + 1e-9)
    if not mask.any():
        raise ValueError(f"window {window_s} holds no sample of time_s [{t[0]}, {t[-1]}]")
    by_row = sat[mask].reshape(int(mask.sum()), n // n_cols, n_cols).any(axis=2)
    return by_row.mean(axis=0)


def summarize_rows(fractions: np.ndarray, min_fraction: float = MIN_ROW_FRACTION) -> dict[str, Any]:
    """Summary over seeds of per-row saturation fractions ``(S, rows)`` (one line per seed).

    Returns ``mean_fraction`` (rows,), ``seeds_saturated`` (rows,): how many seeds have a
    fraction >= ``min_fraction``, ``n_seeds``, and ``rows``: the 1-based rows that saturate
    in a strict majority of the seeds.
    """
    f = np.atleast_2d(np.asarray(fractions, dtype=float))
    n_seeds = f.shape[0]
    count = (f >= min_fraction).sum(axis=0)
    rows = tuple(int(r) + 1 for r in np.flatnonzero(2 * count > n_seeds))
    return {"mean_fraction": f.mean(axis=0), "seeds_saturated": count, "n_seeds": n_seeds, "rows": rows}


def _rows_text(rows: Sequence[int]) -> str:
    if not rows:
        return "none"
    return ("row " if len(rows) == 1 else "rows ") + " and ".join(", ".join(map(str, rows)).rsplit(", ", 1))


def saturation_markdown(entries: Sequence[Mapping[str, Any]], min_fraction: float = MIN_ROW_FRACTION) -> str:
    """The saturation table. ``entries``: dicts with ``scenario``, ``setting`` (1 or 2),
    ``summary`` (:func:`summarize_rows`) and ``paper_rows`` (tuple or None when unknown)."""
    n_rows = max(len(e["summary"]["mean_fraction"]) for e in entries)
    n_seeds = sorted({e["summary"]["n_seeds"] for e in entries})
    lo, hi = WINDOW_S
    lines = [
        "# Saturation by row: our simulator beside the paper's LES",
        "",
        f"Window {lo:g} to {hi:g} s. Per row: the fraction of the window in which at least one turbine of "
        f"the row is saturated (mean over {'/'.join(map(str, n_seeds))} seeds), and in brackets the number of "
        f"seeds in which the row saturates for at least {100 * min_fraction:g} % of the window. "
        "\"Ours\" lists the rows that saturate in a majority of the seeds. Setting 1 is the compensation "
        "loop only (`ccl`), setting 2 compensation plus thrust balance (`ccl_tcl`). Row 1 faces the wind.",
        "",
    ]
    header = ["scenario", "setting", *[f"row {r + 1}" for r in range(n_rows)], "ours", "paper", "agree"]
    lines += ["| " + " | ".join(header) + " |", "|" + "|".join([":---", ":---"] + ["---:"] * n_rows + [":---"] * 3) + "|"]
    for e in entries:
        s = e["summary"]
        cells = [f"{fr:.3f} ({k}/{s['n_seeds']})" for fr, k in zip(s["mean_fraction"], s["seeds_saturated"])]
        cells += [""] * (n_rows - len(cells))
        paper = e.get("paper_rows")
        agree = "—" if paper is None else ("yes" if tuple(paper) == tuple(s["rows"]) else "**no**")
        lines.append("| " + " | ".join([
            f"`{e['scenario']}`", f"{e['setting']}", *cells, _rows_text(s["rows"]),
            "—" if paper is None else _rows_text(paper), agree,
        ]) + " |")
    return "\n".join(lines) + "\n"


def rmse_markdown(entries: Sequence[Mapping[str, Any]]) -> str:
    """The tracking table. ``entries``: dicts with ``scenario``, ``setting``, ``policy`` and
    the per-seed lists ``tracking_rmse_w`` and ``thrust_spread_kn``."""
    lo, hi = WINDOW_S
    n_seeds = sorted({len(e["tracking_rmse_w"]) for e in entries})
    lines = [
        "# Power tracking and thrust spread: our simulator beside the paper's LES",
        "",
        f"RMS of farm reference minus farm power over {lo:g} to {hi:g} s, mean ± sample std over "
        f"{'/'.join(map(str, n_seeds))} seeds (min to max in brackets). The paper gives RMS errors for 13 m/s "
        "(caption of its Fig. 2) and 12.25 m/s (Fig. 5) only, one LES run each, and no thrust-spread number. "
        "Thrust spread: time mean of the std of the nine thrust forces.",
        "",
        "| scenario | setting | ours: RMSE (W) | paper LES: RMSE (W) | ours / paper | ours: thrust spread (kN) |",
        "|:---|:---|---:|---:|---:|---:|",
    ]
    for e in entries:
        r = np.asarray(e["tracking_rmse_w"], dtype=float)
        th = np.asarray(e["thrust_spread_kn"], dtype=float)
        std_r = r.std(ddof=1) if r.size > 1 else 0.0
        std_t = th.std(ddof=1) if th.size > 1 else 0.0
        paper = PAPER_RMSE_W.get((e["scenario"], e["policy"]))
        lines.append(
            f"| `{e['scenario']}` | {e['setting']} (`{e['policy']}`) | {r.mean():.1f} ± {std_r:.1f} "
            f"({r.min():.1f} to {r.max():.1f}) | {'—' if paper is None else f'{paper:.1f}'} | "
            f"{'—' if paper is None else f'{r.mean() / paper:.2f}'} | {th.mean():.1f} ± {std_t:.1f} |"
        )
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- running


def run_reproduce(
    out_dir: str | Path = "reproduce",
    seeds: Sequence[int] = DEFAULT_SEEDS,
    progress: bool = True,
) -> dict[str, Any]:
    """Run both settings on the paper scenarios, write the figures and tables, return them.

    Returns ``{"saturation": [...], "rmse": [...], "files": [...]}`` (the table entries of
    :func:`saturation_markdown` and :func:`rmse_markdown`, and the paths written).
    """
    t0 = time.perf_counter()
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds: at least one seed is needed")
    fig_seed = seeds[0]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # table order: the paper's narrative, from no saturation to the most
    order = sorted(PAPER_SCENARIOS, key=lambda s: -load_scenario(s).wind.wind_speed_m_s)
    figure_scenarios = {"paper_13", "paper_12.75", "paper_12.25"}
    sat_entries, rmse_entries = [], []
    records: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    starts: dict[str, float] = {}
    jobs = [(sc, setting, policy) for sc in order for setting, policy, _ in SETTINGS]
    from tqdm import tqdm

    for sc_name, setting, policy in tqdm(jobs, desc="reproduce", unit="run", disable=not progress):
        scenario = load_scenario(sc_name)
        starts[sc_name] = scenario.reference.signal_start_s
        results = evaluate(policy, scenario, seeds, record=True)
        fractions = np.stack([
            row_saturation_fraction(r.record["saturated"], r.record["time_s"], scenario.layout.cols) for r in results
        ])
        sat_entries.append({
            "scenario": sc_name, "setting": setting, "policy": policy, "summary": summarize_rows(fractions),
            "per_seed_fraction": fractions, "paper_rows": PAPER_SATURATED_ROWS.get((sc_name, policy)),
        })
        rmse_entries.append({
            "scenario": sc_name, "setting": setting, "policy": policy,
            "tracking_rmse_w": [r.metrics["tracking_rmse_w"] for r in results],
            "thrust_spread_kn": [r.metrics["thrust_spread_kn"] for r in results],
        })
        if sc_name in figure_scenarios:
            records[(sc_name, policy)] = results[0].record
        del results

    files = []
    sat_md = saturation_markdown(sat_entries)
    rmse_md = rmse_markdown(rmse_entries)
    for name, text in (("saturation.md", sat_md), ("rmse.md", rmse_md)):
        write_atomic(out / name, text)
        files.append(out / name)
    files += _figures(out, records, rmse_entries, starts, fig_seed)
    print(sat_md)
    print(rmse_md)
    print(f"reproduce: {len(jobs)} evaluations x {len(seeds)} seeds in {time.perf_counter() - t0:.1f} s; wrote {out}")
    return {"saturation": sat_entries, "rmse": rmse_entries, "files": files}


def _figures(out: Path, records, rmse_entries, starts, fig_seed: int) -> list[Path]:
    from .plots import paper_fig_overview, paper_fig_power, paper_fig_thrust

    layout = load_scenario("paper_13").layout
    first_column = [r * layout.cols for r in range(layout.rows)]
    labels = [f"turbine {i} (row {i // layout.cols + 1}, column 1)" for i in first_column]
    rmse_seed = {(e["scenario"], e["policy"]): e["tracking_rmse_w"][0] for e in rmse_entries}

    def settings_for(sc: str, with_rmse: bool) -> list[str]:
        out_labels = []
        for setting, policy, what in SETTINGS:
            text = f"Setting case {setting}: {what}"
            if with_rmse:
                paper = PAPER_RMSE_W.get((sc, policy))
                ours = f"RMSE {rmse_seed[(sc, policy)]:.0f} W"
                text += f"\n{ours} (paper LES {paper:.1f} W)" if paper else f"\n{ours}"
            out_labels.append(text)
        return out_labels

    def recs(sc: str) -> list[dict[str, np.ndarray]]:
        return [records[(sc, policy)] for _, policy, _ in SETTINGS]

    seed_note = f"seed {fig_seed}"
    return [
        paper_fig_overview(
            recs("paper_13"), settings_for("paper_13", True), first_column, labels, out / "fig2_paper_13.png",
            f"Fig. 2 at 13 m/s: generator torque, pitch, thrust (first column) and farm power ({seed_note})",
            starts["paper_13"],
        ),
        paper_fig_power(
            recs("paper_12.75"), settings_for("paper_12.75", False), first_column, labels,
            out / "fig3_paper_12.75_power.png",
            f"Fig. 3 at 12.75 m/s: power of the first-column turbines, setting 1 upper, setting 2 lower ({seed_note}); "
            "shaded: saturated",
            starts["paper_12.75"],
        ),
        paper_fig_power(
            recs("paper_12.25"), settings_for("paper_12.25", False), first_column, labels,
            out / "fig4_paper_12.25_power.png",
            f"Fig. 4 at 12.25 m/s: power of the first-column turbines, setting 1 upper, setting 2 lower ({seed_note}); "
            "shaded: saturated",
            starts["paper_12.25"],
        ),
        paper_fig_thrust(
            recs("paper_12.25"), settings_for("paper_12.25", True), first_column, labels,
            out / "fig5_paper_12.25_thrust.png",
            f"Fig. 5 at 12.25 m/s: thrust forces of the first-column turbines ({seed_note})",
            starts["paper_12.25"],
        ),
    ]
