"""Result tables: paired scores, means with 95 % confidence intervals, per scenario and per tier.

Rows are the results JSONs of single runs (one per policy, scenario and seed). This module
turns them into what the leaderboard writes:

- :func:`add_scores` (:func:`apc_env.scoring.add_scores`, the one scoring path): the primary score of
  every row against the reference policy's anchor on its scenario (:func:`apc_env.scoring.score`): ``ccl_tcl``'s mean is exactly 100;
- :func:`summarize`: per (scenario, policy), the mean and the 95 % confidence half-width
  (Student t over seeds) of the score and of every scalar metric;
- :func:`tier_table`: per (policy, tier) of a group (the held-out test set by default), the
  mean score over the tier's scenarios and seeds with a stratified bootstrap 95 % CI
  (seeds resampled within each scenario, as rliable's stratified bootstrap does);
- :func:`leaderboard_markdown`: ``leaderboard.md``.

Privileged policies (the reference controller that reads the simulator's internal state)
are listed and scored like the others but ranked apart, never as competitors.
"""

from __future__ import annotations

import csv
import math
import zlib
from collections.abc import Collection, Iterable, Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from .. import __version__
from ..evaluation import META_KEYS
from ..metrics import METRICS, SCALAR_METRICS, TABLE_METRICS
from ..safeio import atomic_output
from ..scenario import SUITE_ID, TIERS
from ..scoring import GATE_LIMIT_PCT, GATE_METRIC, REFERENCE_POLICY, SCORE_VERSION, add_scores, passes_gate

__all__ = [
    "BOOTSTRAP_SAMPLES",
    "CEILING_POLICY",
    "ceiling_markdown",
    "PARETO_AXES",
    "headroom_markdown",
    "headroom_table",
    "pareto_points",
    "ROW_KEYS",
    "RUN_KEYS",
    "add_scores",
    "leaderboard_markdown",
    "summarize",
    "tier_table",
    "read_results_csv",
    "write_results_csv",
]

RUN_KEYS: tuple[str, ...] = ("policy", "scenario", "seed")
"""Identity of a run, first in every results JSON and CSV row."""
ROW_KEYS: tuple[str, ...] = (*RUN_KEYS, *META_KEYS, "score", *SCALAR_METRICS)
"""The columns of ``results.csv``: identity, provenance, the primary score, every scalar metric."""
BOOTSTRAP_SAMPLES = 2000
"""Resamples of the stratified bootstrap (fixed generator seed: the tables are reproducible)."""


def _values(runs: Sequence[Mapping[str, Any]], key: str) -> np.ndarray:
    return np.array([float(r[key]) for r in runs if r.get(key) is not None], dtype=float)


@lru_cache(maxsize=None)
def _t975(dof: int) -> float:
    """Student's t 97.5 % quantile for ``dof`` degrees of freedom (scipy's ``ppf`` costs about 0.2 ms a call, and a
    leaderboard's summary asks for it some 12,000 times with a handful of distinct ``dof``)."""
    return float(stats.t.ppf(0.975, dof))


def mean_ci(values: np.ndarray) -> tuple[float, float]:
    """The mean and the half-width of its 95 % Student t interval (NaN half-width for one value)."""
    if values.size == 0:
        return math.nan, math.nan
    mean = float(values.mean())
    if values.size < 2:
        return mean, math.nan
    half = float(_t975(values.size - 1) * values.std(ddof=1) / math.sqrt(values.size))
    return mean, half


def summarize(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per (scenario, policy): tier, group, ``n_seeds``, ``gate_passed`` (fraction of runs), and
    ``{key}_mean`` / ``{key}_ci`` (95 % half-width) of the score and every scalar metric.

    Entries keep the order in which (scenario, policy) pairs first appear in ``rows``.
    """
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["policy"]), []).append(r)
    out = []
    for (scenario, policy), runs in groups.items():
        entry: dict[str, Any] = {
            "scenario": scenario, "policy": policy, "tier": runs[0].get("tier"), "group": runs[0].get("group"),
            "n_seeds": len(runs), "gate_passed": float(np.mean([passes_gate(r) for r in runs])),
        }
        for key in ("score", *SCALAR_METRICS):
            entry[f"{key}_mean"], entry[f"{key}_ci"] = mean_ci(_values(runs, key))
        out.append(entry)
    return out


def _bootstrap_ci(per_scenario: list[np.ndarray], rng: np.random.Generator) -> tuple[float, float]:
    """95 % percentile interval of the grand mean, resampling seeds within each scenario."""
    samples = np.zeros(BOOTSTRAP_SAMPLES)
    total = sum(v.size for v in per_scenario)
    for v in per_scenario:
        idx = rng.integers(0, v.size, size=(BOOTSTRAP_SAMPLES, v.size))
        samples += v[idx].sum(axis=1)
    samples /= total
    lo, hi = np.percentile(samples, [2.5, 97.5])
    return float(lo), float(hi)


def _policy_rng(policy: str) -> np.random.Generator:
    """The bootstrap's generator for one policy: seeded by its name, so that a policy's CIs do not
    depend on which other policies share the table."""
    return np.random.default_rng([0, zlib.crc32(policy.encode())])


def tier_table(rows: Sequence[Mapping[str, Any]], group: str = "test") -> dict[str, dict[str, tuple[float, float, float]]]:
    """``{policy: {tier or "overall": (mean, ci_low, ci_high)}}`` of the score over a group's scenarios and seeds.

    The mean weights every (scenario, seed) run equally; the CI is a stratified bootstrap
    (:data:`BOOTSTRAP_SAMPLES` resamples, seeds resampled within each scenario). A policy that
    did not run on every scenario of a tier gets no entry for it (it is not comparable there).
    """
    scoped = [r for r in rows if r.get("group") == group and r.get("score") is not None]
    scenarios_of: dict[str, set[str]] = {}
    for r in scoped:
        scenarios_of.setdefault(r["tier"], set()).add(r["scenario"])
    out: dict[str, dict[str, tuple[float, float, float]]] = {}
    for policy in dict.fromkeys(r["policy"] for r in scoped):
        rng = _policy_rng(policy)
        mine = [r for r in scoped if r["policy"] == policy]
        out[policy] = {}
        for tier in [t for t in TIERS if t in scenarios_of] + ["overall"]:
            wanted = set().union(*scenarios_of.values()) if tier == "overall" else scenarios_of[tier]
            runs = [r for r in mine if r["scenario"] in wanted]
            if {r["scenario"] for r in runs} != wanted:
                continue
            per = [np.array([float(r["score"]) for r in runs if r["scenario"] == s]) for s in sorted(wanted)]
            mean = float(np.mean(np.concatenate(per)))
            lo, hi = _bootstrap_ci(per, rng)
            out[policy][tier] = (mean, lo, hi)
    return out


def write_results_csv(rows: Sequence[Mapping[str, Any]], path: str | Path) -> None:
    """One CSV row per run, columns :data:`ROW_KEYS` (floats written exactly, with ``repr``); written whole
    or not at all (:func:`apc_env.safeio.atomic_output`)."""
    with atomic_output(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(ROW_KEYS), extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: ("" if v is None else repr(v) if isinstance(v, float) else v) for k, v in r.items()})



_STRING_COLUMNS = frozenset(k for k in (*RUN_KEYS, *META_KEYS) if k != "seed")
"""The text columns of ``results.csv``; ``seed`` is an integer and every other column a float."""


def read_results_csv(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a ``results.csv`` (:func:`write_results_csv`) with their types back: the identity and
    provenance columns as text, ``seed`` an integer, the score and metrics floats (exact: they were written
    with ``repr``), empty cells None. Columns of other names (an older file's) are read as floats."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [{k: None if v == "" else int(v) if k == "seed" else v if k in _STRING_COLUMNS else float(v)
             for k, v in row.items()} for row in rows]

# --------------------------------------------------------------------------- markdown


def _fmt(value: float, fmt: str) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, fmt)


def _pm(mean: float, half: float, fmt: str) -> str:
    if mean is None or math.isnan(mean):
        return "n/a"
    if half is None or math.isnan(half):
        return format(mean, fmt)
    return f"{format(mean, fmt)} ± {format(half, fmt)}"


def _table(header: Sequence[str], body: Sequence[Sequence[str]], align: str) -> list[str]:
    rule = "|" + "|".join("---:" if a == "r" else ":---" for a in align) + "|"
    return ["| " + " | ".join(header) + " |", rule] + ["| " + " | ".join(r) + " |" for r in body]


def _ranked(policies: Iterable[str], key, privileged: Collection[str]) -> list[tuple[str, str]]:
    """(rank label, policy): competitors by descending key, those without a value (a key of inf: a
    policy that cannot act on every scenario of the table) after them unranked, then the privileged ones."""
    comp = sorted((p for p in policies if p not in privileged), key=key)
    ranked = [p for p in comp if key(p)[0] != math.inf]
    out = [(str(i), p) for i, p in enumerate(ranked, 1)] + [("—", p) for p in comp if p not in ranked]
    return out + [("—", p) for p in sorted(p for p in policies if p in privileged)]


def _name(policy: str, privileged: Collection[str]) -> str:
    return f"`{policy}` (privileged)" if policy in privileged else f"`{policy}`"


def scenario_table(summary: Sequence[Mapping[str, Any]], scenario: str, privileged: Collection[str] = ()) -> list[str]:
    """One scenario's policies ranked by mean score: the score and every table metric, mean ± 95 % CI."""
    entries = {e["policy"]: e for e in summary if e["scenario"] == scenario}

    def key(p: str) -> tuple[float, str]:
        m = entries[p]["score_mean"]
        return (-m if not math.isnan(m) else math.inf, p)

    header = ["rank", "policy", "score", "gate", *(METRICS[k].header for k in TABLE_METRICS), "n"]
    body = []
    for rank, p in _ranked(entries, key, privileged):
        e = entries[p]
        cells = [rank, _name(p, privileged), _pm(e["score_mean"], e["score_ci"], ".1f"), _fmt(e["gate_passed"], ".0%")]
        for k in TABLE_METRICS:
            m = METRICS[k]
            mean, half = e[f"{k}_mean"], e[f"{k}_ci"]
            cells.append(_pm(m.display(mean) if not math.isnan(mean) else mean,
                             m.display(half) if not math.isnan(half) else half, m.fmt))
        cells.append(str(e["n_seeds"]))
        body.append(cells)
    return _table(header, body, "rlrr" + "r" * len(TABLE_METRICS) + "r")


def _tier_markdown(table: dict[str, dict[str, tuple[float, float, float]]], group: str, privileged: Collection[str],
                   cell: str) -> list[str]:
    """A per-tier table of (mean, low, high) entries, ranked by overall; ``cell`` formats one value."""
    tiers = [t for t in TIERS if any(t in v for v in table.values())]
    cols = [*tiers, "overall"]

    def key(p: str) -> tuple[float, str]:
        v = table[p].get("overall")
        return (-v[0] if v else math.inf, p)

    header = ["rank", "policy", *(f"{c} ({group})" if c == "overall" else c for c in cols)]
    body = []
    for rank, p in _ranked(table, key, privileged):
        cells = [rank, _name(p, privileged)]
        for c in cols:
            v = table[p].get(c)
            cells.append("—" if v is None else f"{format(v[0], cell)} [{format(v[1], cell)}, {format(v[2], cell)}]")
        body.append(cells)
    return _table(header, body, "rl" + "r" * len(cols))


def tier_markdown(rows: Sequence[Mapping[str, Any]], group: str = "test", privileged: Collection[str] = ()) -> list[str]:
    """The per-tier score table of a group: mean [95 % CI] per tier and overall, ranked by overall."""
    return _tier_markdown(tier_table(rows, group), group, privileged, ".1f")


def paired_table(rows: Sequence[Mapping[str, Any]], group: str = "test",
                 reference: str = REFERENCE_POLICY) -> dict[str, dict[str, tuple[float, float, float]]]:
    """``{policy: {tier or "overall": (mean, ci_low, ci_high)}}`` of the paired difference in score to
    ``reference`` on the same scenario and seed (the reference's own seed noise cancels), with the
    stratified bootstrap of :func:`tier_table` (differences resampled within each scenario)."""
    scoped = [r for r in rows if r.get("group") == group and r.get("score") is not None]
    ref = {(r["scenario"], r["seed"]): float(r["score"]) for r in scoped if r["policy"] == reference}
    diffs = [{**r, "score": float(r["score"]) - ref[(r["scenario"], r["seed"])]} for r in scoped
             if r["policy"] != reference and (r["scenario"], r["seed"]) in ref]
    return tier_table(diffs, group)


def paired_markdown(rows: Sequence[Mapping[str, Any]], group: str = "test", privileged: Collection[str] = ()) -> list[str]:
    """The paired-difference table: each policy's score minus the reference's on the same runs, per tier."""
    return _tier_markdown(paired_table(rows, group), group, privileged, "+.1f")


FLOOR_METRICS: tuple[str, ...] = ("tracking_rmse_w", "tracking_1min_max_pct", "thrust_spread_kn", "thrust_del_kn",
                                   "pitch_travel_deg_s", "saturated_fraction")
"""The metrics of the floors table: what each policy reaches, per tier."""


def floors_markdown(rows: Sequence[Mapping[str, Any]], group: str = "test", privileged: Collection[str] = ()) -> list[str]:
    """Per tier of a group: every policy's mean score and mean metrics, each ± the 95 % CI half-width of the
    per-scenario means (Student t over scenarios x seeds treated as one sample)."""
    scoped = [r for r in rows if r.get("group") == group and r.get("score") is not None]
    tiers = [t for t in TIERS if any(r["tier"] == t for r in scoped)]
    lines: list[str] = []
    for tier in tiers:
        mine = [r for r in scoped if r["tier"] == tier]
        n_sc = len({r["scenario"] for r in mine})
        full = {p for p in dict.fromkeys(r["policy"] for r in mine)
                if len({r["scenario"] for r in mine if r["policy"] == p}) == n_sc}
        header = ["policy", "score", *(METRICS[k].header for k in FLOOR_METRICS)]
        body = []
        order = sorted(full, key=lambda p: (p in privileged, -np.mean([r["score"] for r in mine if r["policy"] == p]), p))
        for p in order:
            runs = [r for r in mine if r["policy"] == p]
            cells = [_name(p, privileged), _pm(*mean_ci(_values(runs, "score")), ".1f")]
            for k in FLOOR_METRICS:
                m, h = mean_ci(_values(runs, k))
                cells.append(_pm(m * METRICS[k].display_scale, h * METRICS[k].display_scale, METRICS[k].fmt))
            body.append(cells)
        lines += [f"**{tier}** ({n_sc} scenarios x {len(mine) // max(len(full), 1) // max(n_sc, 1)} seeds)", ""]
        lines += _table(header, body, "l" + "r" * (1 + len(FLOOR_METRICS))) + [""]
    return lines


def reproduction_markdown(rows: Sequence[Mapping[str, Any]], privileged: Collection[str] = ()) -> list[str]:
    """The score of every policy on each scenario of the reproduction group (the paper's four), mean ± 95 % CI."""
    summary = summarize([r for r in rows if r.get("group") == "reproduction"])
    scenarios = list(dict.fromkeys(s["scenario"] for s in summary))
    policies = list(dict.fromkeys(s["policy"] for s in summary))
    body = []
    for p in policies:
        cells = [_name(p, privileged)]
        for sc in scenarios:
            e = next((x for x in summary if x["scenario"] == sc and x["policy"] == p), None)
            cells.append("—" if e is None else _pm(e["score_mean"], e["score_ci"], ".1f"))
        body.append(cells)
    return _table(["policy", *scenarios], body, "l" + "r" * len(scenarios))


CEILING_POLICY = "search"
"""The privileged search (``baselines.search``): the task's measured ceiling, read by the headroom table."""


def _tier_means(rows: Sequence[Mapping[str, Any]], group: str, policies: Collection[str]) -> dict[str, dict[str, float]]:
    """``{tier or "overall": {policy: mean score}}`` of the policies with an entry there (:func:`tier_table`)."""
    table = tier_table([r for r in rows if r["policy"] in policies], group)
    out: dict[str, dict[str, float]] = {}
    for p, tiers in table.items():
        for tier, (mean, _, _) in tiers.items():
            out.setdefault(tier, {})[p] = mean
    return out


def _paired_in(rows: Sequence[Mapping[str, Any]], group: str, policy: str, other: str, tier: str):
    """(mean, low, high) of ``policy`` minus ``other`` on the same scenario and seed, over a tier (or
    overall) of a group, stratified bootstrap 95 % CI (:func:`paired_table`); None if not comparable."""
    mine = [r for r in rows if r["policy"] in (policy, other)]
    return paired_table(mine, group, reference=other).get(policy, {}).get(tier)


def headroom_table(rows: Sequence[Mapping[str, Any]], group: str, baselines: Collection[str],
                   privileged: Collection[str] = (), ceiling: str = CEILING_POLICY) -> list[dict[str, Any]]:
    """Per tier of a group (and overall): the best non-learned baseline (the non-privileged policy of
    ``baselines`` with the highest mean score there), the ceiling minus it and the best agent (a policy
    not in ``baselines``) minus it, each paired on the same scenario and seed with a stratified
    bootstrap 95 % CI; None where there is no such policy or it has no entry in the tier."""
    scoped = [r for r in rows if r.get("group") == group and r.get("score") is not None]
    names = set(dict.fromkeys(r["policy"] for r in scoped))
    fair = {p for p in names if p in baselines and p not in privileged}
    learned = {p for p in names if p not in baselines and p not in privileged}
    best_fair, best_agent = _tier_means(scoped, group, fair), _tier_means(scoped, group, learned)
    out = []
    for tier in [*[t for t in TIERS if t in best_fair], "overall"]:
        if tier not in best_fair:
            continue
        base = max(best_fair[tier], key=lambda p: (best_fair[tier][p], p))
        agents = best_agent.get(tier, {})
        agent = max(agents, key=lambda p: (agents[p], p)) if agents else None
        out.append({
            "tier": tier, "best": base, "best_score": best_fair[tier][base],
            "ceiling": _paired_in(scoped, group, ceiling, base, tier) if ceiling in names else None,
            "agent": agent, "agent_gain": None if agent is None else _paired_in(scoped, group, agent, base, tier),
        })
    return out


def headroom_markdown(rows: Sequence[Mapping[str, Any]], group: str = "test", baselines: Collection[str] = (),
                      privileged: Collection[str] = (), ceiling: str = CEILING_POLICY) -> list[str]:
    """The headroom table of a group: per tier, the ceiling and the best agent against the best non-learned
    baseline (paired score differences, stratified bootstrap 95 % CI), and the share of the headroom the
    agent takes (its mean gain over the ceiling's)."""
    def ci(v) -> str:
        return "—" if v is None else f"{v[0]:+.1f} [{v[1]:+.1f}, {v[2]:+.1f}]"

    body = []
    for e in headroom_table(rows, group, baselines, privileged, ceiling):
        room, gain = e["ceiling"], e["agent_gain"]
        share = (f"{100.0 * gain[0] / room[0]:.0f} %" if room is not None and gain is not None and room[0] > 0
                 and gain[0] >= 0 else "—")  # an agent below the best baseline takes no share of the room
        body.append([e["tier"], f"`{e['best']}` ({e['best_score']:.1f})", ci(room),
                     "—" if e["agent"] is None else f"`{e['agent']}`", ci(gain), share])
    header = ["tier", "best non-learned (score)", f"ceiling `{ceiling}` − it", "best agent", "agent − it",
              "agent's share"]
    return _table(header, body, "llrlrr")


def ceiling_markdown(rows: Sequence[Mapping[str, Any]], group: str = "test", privileged: Collection[str] = (),
                     ceiling: str = CEILING_POLICY) -> list[str]:
    """The ceiling against every non-privileged policy of a group: per tier, the ceiling's score minus the
    policy's on the same scenario and seed (mean [95 % CI], stratified bootstrap), the closest policy first;
    with a column that says whether every tier's CI is above zero."""
    scoped = [r for r in rows if r.get("group") == group and r.get("score") is not None]
    names = [p for p in dict.fromkeys(r["policy"] for r in scoped) if p != ceiling and p not in privileged]
    if not any(r["policy"] == ceiling for r in scoped):
        return []
    table = {p: paired_table(scoped, group, reference=p).get(ceiling, {}) for p in names}
    tiers = [t for t in TIERS if any(t in v for v in table.values())]
    cols = [*tiers, "overall"]
    order = sorted(names, key=lambda p: (table[p].get("overall", (math.inf,))[0], p))
    body = []
    for p in order:
        cells = [f"`{p}`"]
        for c in cols:
            v = table[p].get(c)
            cells.append("—" if v is None else f"{v[0]:+.1f} [{v[1]:+.1f}, {v[2]:+.1f}]")
        cells.append("yes" if all(v[1] > 0 for v in table[p].values()) else "**no**")
        body.append(cells)
    header = [f"`{ceiling}` minus", *(f"{c} ({group})" if c == "overall" else c for c in cols), "every CI > 0"]
    return _table(header, body, "l" + "r" * len(cols) + "r")


PARETO_AXES: tuple[str, str] = ("tracking_rmse_w", "thrust_spread_kn")
"""The benchmark's two axes: tracking RMSE (lower is better) against thrust spread (lower is better)."""


def pareto_points(rows: Sequence[Mapping[str, Any]], group: str = "test") -> dict[str, list[dict[str, Any]]]:
    """``{tier or "overall": [{"policy", "x", "y", "front"}]}``: each policy's mean of the two axes
    (:data:`PARETO_AXES`) over a tier's scenarios and seeds (only policies with a run on every scenario
    of the tier, as :func:`tier_table`), and whether it is on the Pareto front (no other policy is at
    least as good on both axes and better on one)."""
    scoped = [r for r in rows if r.get("group") == group]
    scenarios_of: dict[str, set[str]] = {}
    for r in scoped:
        scenarios_of.setdefault(r["tier"], set()).add(r["scenario"])
    out: dict[str, list[dict[str, Any]]] = {}
    for tier in [t for t in TIERS if t in scenarios_of] + ["overall"]:
        wanted = set().union(*scenarios_of.values()) if tier == "overall" else scenarios_of[tier]
        points = []
        for p in dict.fromkeys(r["policy"] for r in scoped):
            runs = [r for r in scoped if r["policy"] == p and r["scenario"] in wanted]
            if {r["scenario"] for r in runs} != wanted:
                continue
            x, y = (float(np.mean(_values(runs, k))) for k in PARETO_AXES)
            points.append({"policy": p, "x": x, "y": y})
        for pt in points:
            pt["front"] = not any(q["x"] <= pt["x"] and q["y"] <= pt["y"] and (q["x"] < pt["x"] or q["y"] < pt["y"])
                                  for q in points)
        if points:
            out[tier] = points
    return out


def leaderboard_markdown(
    rows: Sequence[Mapping[str, Any]], seeds: Sequence[int] | None = None, privileged: Collection[str] = (),
    baselines: Collection[str] | None = None,
) -> str:
    """The text of ``leaderboard.md``: per-tier scores on the test set, the reproduction group, each scenario;
    with ``baselines`` (the non-learned policies' names) and the ceiling's runs, the headroom table too."""
    summary = summarize(rows)
    scenarios = list(dict.fromkeys(s["scenario"] for s in summary))
    policies = list(dict.fromkeys(s["policy"] for s in summary))
    first = rows[0] if rows else {}
    seed_text = "" if seeds is None else f" (seeds {', '.join(str(s) for s in seeds)})"
    lines = [
        "# apc-bench leaderboard",
        "",
        f"Env `{first.get('env_id')}`, suite `{first.get('suite', SUITE_ID)}`, score `{first.get('score_version', SCORE_VERSION)}`, "
        f"backend `{first.get('backend')}`, apc-bench {first.get('version', __version__)}. {len(policies)} policies x "
        f"{len(scenarios)} scenarios{seed_text}, one episode per seed; metrics over each scenario's evaluation window.",
        "",
        f"**Score**: 100 is `{REFERENCE_POLICY}`'s mean (the paper's controller) on the same scenario and seeds; higher is better. "
        "Loads (thrust spread 1/2, thrust DEL 1/4, pitch travel 1/4) enter as log-ratios to the reference, tracking "
        "costs one point per 0.01 % of farm rating of mean absolute error, and a run whose 1-minute mean error "
        f"exceeds {GATE_LIMIT_PCT:g} % of farm rating (`{GATE_METRIC}`) scores at most 0 (README, 'The primary score'). "
        "`gate` is the fraction of seeds that passed.",
        "",
    ]
    for group, title in (("test", "the held-out test set"), ("validation", "the validation scenarios")):
        if any(r.get("group") == group for r in rows):
            lines += [
                f"## The primary score on {title}, per tier",
                "",
                "Mean over the tier's scenarios and seeds; in brackets a stratified bootstrap 95 % CI (seeds resampled "
                "within scenarios). A policy that cannot act on every scenario of a tier has no entry there.",
                "",
                *tier_markdown(rows, group, privileged),
                "",
                f"Paired with `{REFERENCE_POLICY}`: each policy's score minus the reference's on the same scenario and "
                "seed (stratified bootstrap 95 % CI; a CI that excludes 0 is a difference beyond seed noise):",
                "",
                *paired_markdown(rows, group, privileged),
                "",
                f"What each policy reaches on {title}, per tier (mean ± 95 % CI over scenarios x seeds):",
                "",
                *floors_markdown(rows, group, privileged),
            ]
            if baselines is not None and any(r["policy"] == CEILING_POLICY and r.get("group") == group for r in rows):
                lines += [
                    f"The headroom on {title}: per tier, the ceiling (`{CEILING_POLICY}`, privileged) and the best "
                    "agent against the best non-learned baseline, paired on the same scenario and seed "
                    "(stratified bootstrap 95 % CI):",
                    "",
                    *headroom_markdown(rows, group, baselines, privileged),
                    "",
                ]
    if any(r.get("group") == "reproduction" for r in rows):
        lines += ["## The paper's scenarios (the reproduction group, reported apart)", "",
                  *reproduction_markdown(rows, privileged=privileged), ""]
    lines += [
        "## Per scenario",
        "",
        "Mean ± 95 % CI half-width (Student t over seeds) of the score and of each metric.",
        "",
    ]
    for sc in scenarios:
        tier = next(e["tier"] for e in summary if e["scenario"] == sc)
        group = next(e["group"] for e in summary if e["scenario"] == sc)
        label = ", ".join(x for x in (group, tier and f"tier {tier}") if x)
        lines += [f"### `{sc}`" + (f" ({label})" if label else ""), "", *scenario_table(summary, sc, privileged), ""]
    return "\n".join(lines)
