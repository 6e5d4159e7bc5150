"""Agents reported like an RL paper: learning curves over training seeds, IQM and stratified-bootstrap CIs.

Two commands, both reading run folders as ``apc-bench train`` writes them (a shipped
configuration is a folder of runs, one per training seed: ``models/NAME/seed1``, ...):

``python -m apc_env.app.agents_report curves models/NAME ... --out models/learning_curves.png``
    the primary score on the validation scenarios (each run's ``evaluations.csv``: the mean
    over the evaluation scenarios and seeds) against env steps (farm control steps of
    0.1 s), the mean over training seeds and a 95 % CI (Student t over the seeds), one line
    per configuration; the non-learned baselines' levels on the same episodes as
    horizontal lines (computed once and kept in ``models/val_baselines.json``). Also
    prints and writes (``--table``) the score at each evaluation point.

``python -m apc_env.app.agents_report test models/NAME ... --out DIR``
    runs the leaderboard (:func:`apc_env.app.leaderboard.run_leaderboard`, the one
    evaluation path) on the held-out test scenarios, once for the non-learned baselines
    (``DIR/baselines``) and once for every training seed of every configuration
    (``DIR/agents``), then aggregates as Agarwal et al.
    (NeurIPS 2021) recommend, with ``rliable``: per configuration, the interquartile mean
    (IQM) of the scores over runs x test scenarios (a run's score on a scenario is its mean
    over the episode seeds), its stratified-bootstrap 95 % CI (runs resampled within each
    scenario), the probability of improvement over ``ccl_tcl`` and over the best
    non-learned, non-privileged baseline, and the paired difference to that baseline (mean
    over scenarios of agent - baseline per run, bootstrap CI). A configuration is compared
    only on the scenarios it can act on (a 9-turbine single-agent policy: the 3 x 3 ones).

``python -m apc_env.app.agents_report efficiency models/NAME ... --table DIR/efficiency.md``
    the sample-efficiency table: per configuration, the farm steps and the wall time (the
    runs' ``wall_s``: this machine's, evaluations included) at which each training seed's
    validation score first reached 100, 125 and 150, their IQM over the seeds and its
    stratified-bootstrap 95 % CI. Resolution: the evaluation interval (the first evaluation at
    or above the level). A seed that never reached a level within its budget counts at its
    budget, and the entry is then a lower bound, marked ``>=``, with how many seeds reached it.

``python -m apc_env.app.agents_report compare RESULTS.csv ... --agent NAME --base teq_ccl_ff``
    the paired comparison of a configuration's runs (the policies ``NAME_seed*`` of the
    leaderboards' results) with a baseline on the same scenarios and episode seeds, per tier
    and overall: the mean of agent minus baseline over runs x episodes, its 95 % CI by the
    stratified bootstrap (the paired differences resampled within each scenario), and, given
    the rows of a ceiling policy (``--ceiling search``), the fraction of the baseline's gap to
    the ceiling that the agent closes per tier (agent minus baseline over ceiling minus
    baseline, both means over the same scenarios and seeds).

``python -m apc_env.app.agents_report shifted POLICY ... --condition SCENARIO KEY=VALUE ... --base teq_ccl_ff``
    policies on conditions outside their training scenarios (a scenario with overrides: another
    wind speed, direction or turbulence), each minus the baseline on the same episodes.

``python -m apc_env.app.agents_report feedback-residual --gains 20 40``
    the correction a residual agent needs room for to act as a fixed thrust feedback on
    ``teq_ccl_ff`` (its size per turbine and step on the validation scenarios).

``rliable.library`` (its bootstrap) imports ``arch``, which fails to import with the
installed pandas (``TypeError: deprecate_kwarg()``); when it does, :func:`interval` uses
the same stratified resampling (rliable's ``StratifiedBootstrap``: runs drawn with
replacement within each task; percentile interval) written out here, and the output says
which one was used. The point estimates always come from ``rliable.metrics``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..safeio import atomic_output, write_atomic

NON_LEARNED = ("ccl_tcl", "prop_ccl", "teq_ccl", "teq_ccl_ff", "ccl_tcl_ff", "teq_ccl_aw", "teq_tfb")
"""The non-privileged, non-learned baselines an agent must beat (the best of them on the test set)."""
LEVELS = ("uniform", "ccl_tcl", "prop_ccl", "teq_ccl", "teq_ccl_ff", "ccl_tcl_ff", "teq_ccl_aw", "teq_tfb")
"""Baselines drawn as levels in the learning curves."""
REPS = 5000
"""Bootstrap resamples."""


# ---------------------------------------------------------------------------- statistics

def _rliable_library():
    try:
        from rliable import library

        return library
    except Exception:  # noqa: BLE001 - arch fails to import with the installed pandas (see the docstring)
        return None


def bootstrap_backend() -> str:
    return "rliable.library" if _rliable_library() is not None else "apc_env.app.agents_report (rliable.library does not import)"


def interval(fn: Callable[..., float], *scores: np.ndarray, reps: int = REPS, seed: int = 0) -> tuple[float, float, float]:
    """``(point, low, high)``: ``fn`` of score matrices (runs, tasks) and its stratified-bootstrap 95 % CI.

    Each matrix is resampled independently, runs with replacement within each task.
    """
    point = float(fn(*scores))
    lib = _rliable_library()
    if lib is not None:
        rs = np.random.RandomState(seed)
        if len(scores) == 1:
            bs = lib.StratifiedBootstrap(scores[0], random_state=rs)
        else:
            bs = lib.StratifiedIndependentBootstrap(*scores, random_state=rs)
        lo, hi = bs.conf_int(fn, reps=reps, method="percentile")
        return point, float(np.ravel(lo)[0]), float(np.ravel(hi)[0])
    rng = np.random.default_rng(seed)
    samples = np.empty(reps)
    for k in range(reps):
        drawn = []
        for m in scores:
            n, t = m.shape
            drawn.append(np.take_along_axis(m, rng.integers(0, n, size=(n, t)), axis=0))
        samples[k] = fn(*drawn)
    lo, hi = np.percentile(samples, [2.5, 97.5])
    return point, float(lo), float(hi)


def iqm(scores: np.ndarray) -> float:
    from rliable import metrics

    return float(metrics.aggregate_iqm(scores))


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) averaged over tasks (ties count half), rliable's definition."""
    from rliable import metrics

    return float(metrics.probability_of_improvement(x, y))


def mean_difference(d: np.ndarray) -> float:
    return float(np.mean(d))


def t_interval(values: Sequence[float]) -> tuple[float, float]:
    """Mean and the half width of a 95 % Student-t interval (0 for one value)."""
    v = np.asarray(values, dtype=float)
    if len(v) < 2:
        return float(v.mean()), 0.0
    from scipy import stats

    return float(v.mean()), float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))


# ---------------------------------------------------------------------------- run folders

def runs_of(config_dir: Path) -> list[Path]:
    """The run folders of a configuration (sorted by seed), or the folder itself if it is a run."""
    config_dir = Path(config_dir)
    if (config_dir / "evaluations.csv").is_file():
        return [config_dir]
    runs = [p for p in config_dir.iterdir() if (p / "evaluations.csv").is_file()]
    return sorted(runs, key=lambda p: int("".join(c for c in p.name if c.isdigit()) or 0))


def read_curve(run: Path) -> list[dict[str, float]]:
    with (run / "evaluations.csv").open() as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


def model_row(run: Path) -> dict[str, float]:
    """The evaluation of the network a run's model/ holds: the row at its ``num_timesteps`` (model.json), which
    is the last row unless the run kept its best evaluation's network (ARS ``final_model: best_validation``)."""
    curve = read_curve(run)
    meta = run / "model" / "model.json"
    if meta.is_file():
        step = json.loads(meta.read_text()).get("num_timesteps")
        rows = [r for r in curve if int(r["step"]) == step]
        if rows:
            return rows[-1]
    return curve[-1]


def run_config(run: Path) -> Any:
    from agents.config import read_run_config

    return read_run_config(run)[1]


# ---------------------------------------------------------------------------- curves

def baseline_scores(configs: Sequence[Path], cache: Path) -> dict[str, dict[str, float]]:
    """``{baseline: {scenario: mean primary score}}`` of each level baseline on the evaluation episodes
    of the runs (their ``eval_scenarios``, ``eval_overrides`` and ``eval_seeds``), cached in ``cache``."""
    from apc_env.app.specs import evaluate
    from apc_env.scenario import load_scenario

    args = run_config(runs_of(configs[0])[0])
    key = json.dumps({"scenarios": args.eval_scenarios, "overrides": args.eval_overrides, "seeds": args.eval_seeds},
                     sort_keys=True)
    saved = json.loads(cache.read_text()) if cache.is_file() else {}
    per: dict[str, dict[str, float]] = dict(saved.get("per_scenario", {})) if saved.get("key") == key else {}
    if set(LEVELS) <= set(per):
        return {name: per[name] for name in LEVELS}
    for name in (n for n in LEVELS if n not in per):  # a level added since the cache was written
        per[name] = {}
        for sc in args.eval_scenarios:
            res = evaluate(name, load_scenario(sc, **args.eval_overrides), list(args.eval_seeds))
            per[name][sc] = float(np.mean([r.metrics["score"] for r in res]))
    per = {name: per[name] for name in LEVELS}
    levels = {name: float(np.mean(list(v.values()))) for name, v in per.items()}
    write_atomic(cache, json.dumps({"key": key, "levels": levels, "per_scenario": per}, indent=1) + "\n")
    return per


def baseline_levels(configs: Sequence[Path], cache: Path) -> dict[str, float]:
    """Mean primary score of each level baseline on the evaluation episodes of the runs (every scenario
    has the same seeds, so this is the mean of the per-scenario means)."""
    return {name: float(np.mean(list(v.values()))) for name, v in baseline_scores(configs, cache).items()}


def validation_aggregate(configs: Sequence[Path], cache: Path) -> dict[str, Any]:
    """:func:`aggregate` of the evaluations on the validation scenarios of the networks the runs keep (the last
    row of each ``evaluations.csv``, or the selected one: :func:`model_row`; its ``score:<scenario>`` columns),
    against the baselines on the same episodes."""
    table: dict[str, dict[str, float]] = {b: dict(v) for b, v in baseline_scores(configs, cache).items()}
    names: dict[str, list[str]] = {}
    for cfg in configs:
        names[Path(cfg).name] = []
        for run in runs_of(cfg):
            final = model_row(run)
            name = f"{Path(cfg).name}_seed{run_config(run).seed}"
            table[name] = {k.split(":", 1)[1]: v for k, v in final.items() if k.startswith("score:")}
            names[Path(cfg).name].append(name)
    return aggregate(table, names)


def curves(configs: Sequence[Path], labels: Sequence[str] | None = None) -> dict[str, dict[str, Any]]:
    """Per configuration: env steps, mean score, CI half width and the per-seed scores at each evaluation."""
    out = {}
    for k, cfg in enumerate(configs):
        runs = runs_of(cfg)
        rows = [read_curve(r) for r in runs]
        n = min(len(r) for r in rows)
        steps = [int(rows[0][i]["env_steps"]) for i in range(n)]
        per_seed = [[r[i]["score"] for r in rows] for i in range(n)]
        stats = [t_interval(v) for v in per_seed]
        label = labels[k] if labels else Path(cfg).name
        out[label] = {"env_steps": steps, "mean": [s[0] for s in stats], "ci": [s[1] for s in stats],
                      "per_seed": per_seed, "seeds": [run_config(r).seed for r in runs],
                      "wall_s": [float(r[n - 1]["wall_s"]) for r in rows]}
    return out


def plot_curves(data: dict[str, dict[str, Any]], levels: dict[str, float], out: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(12, 4.6), dpi=110)
    styles = {"uniform": ("tab:gray", "--"), "ccl_tcl": ("black", ":"), "prop_ccl": ("tab:olive", "-."),
              "teq_ccl": ("tab:red", "--"), "teq_ccl_ff": ("tab:brown", "-"), "ccl_tcl_ff": ("tab:purple", ":"),
              "teq_ccl_aw": ("tab:pink", "--"), "teq_tfb": ("tab:green", "-")}
    for a in (ax, zoom):
        for label, d in data.items():
            x = np.asarray(d["env_steps"]) / 1e6
            m, ci = np.asarray(d["mean"]), np.asarray(d["ci"])
            line, = a.plot(x, m, marker="o", ms=3, label=f"{label} ({len(d['seeds'])} seeds)")
            a.fill_between(x, m - ci, m + ci, color=line.get_color(), alpha=0.2)
        for name, value in levels.items():
            color, ls = styles.get(name, ("tab:brown", "-."))
            a.axhline(value, color=color, ls=ls, lw=1.1, label=f"{name} ({value:.1f})")
        a.set_xlabel("env steps (farm control steps of 0.1 s), millions")
        a.grid(True, alpha=0.3)
    ax.set_ylabel("primary score, validation (100 = ccl_tcl)")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="lower right")
    # the zoom frames the curves and the best baseline (no lower than 15 below ccl_tcl): the
    # differences that matter here are tenths of a point
    top = max(max(levels.values()), max(max(np.asarray(d["mean"]) + np.asarray(d["ci"])) for d in data.values()))
    low = min(max(levels.values()), min(min(np.asarray(d["mean"]) - np.asarray(d["ci"])) for d in data.values()))
    low = max(low, levels.get("ccl_tcl", 100.0) - 15)
    pad = max(0.3, 0.1 * (top - low))
    zoom.set_ylim(low - pad, top + pad)
    zoom.set_title("zoom on the curves and the best baseline")
    fig.tight_layout()
    with atomic_output(out) as tmp:
        fig.savefig(tmp, format=Path(out).suffix.lstrip(".") or "png")
    plt.close(fig)
    return out


def curves_table(data: dict[str, dict[str, Any]]) -> str:
    lines = ["| configuration | env steps | validation score, mean +- 95 % CI over seeds | per seed |", "|---|---|---|---|"]
    for label, d in data.items():
        for x, m, c, s in zip(d["env_steps"], d["mean"], d["ci"], d["per_seed"]):
            lines.append(f"| {label} | {x:,} | {m:.1f} +- {c:.1f} | {', '.join(f'{v:.1f}' for v in s)} |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- the test set

def test_scenarios() -> list[str]:
    from apc_env.scenario import list_scenarios, load_scenario

    return [s for s in list_scenarios() if load_scenario(s).group == "test"]


def agent_names(configs: Sequence[Path]) -> tuple[dict[str, list[str]], list[str]]:
    """``({configuration: [NAME_seedS, ...]}, [NAME_seedS=PATH, ...])`` of the runs of each configuration."""
    names: dict[str, list[str]] = {}
    specs = []
    for cfg in configs:
        names[Path(cfg).name] = []
        for run in runs_of(cfg):
            name = f"{Path(cfg).name}_seed{run_config(run).seed}"
            names[Path(cfg).name].append(name)
            specs.append(f"{name}={run}")
    return names, specs


def run_test_leaderboard(configs: Sequence[Path], out: Path, seeds: Sequence[int], workers: int, resume: bool,
                         part: str, *, scenarios: Sequence[str] | None = None, ray: str | None = None) -> None:
    """The leaderboard on the test scenarios (or ``scenarios``): of the non-learned baselines
    (``part="baselines"``, in ``out/baselines``) or of every run of every configuration (``"agents"``,
    in ``out/agents``; the leaderboard adds the reference ``ccl_tcl`` itself); on Ray when ``ray`` is an
    address (``apc-bench sweep``)."""
    from apc_env.app.leaderboard import run_leaderboard

    policies = list(NON_LEARNED) if part == "baselines" else agent_names(configs)[1]
    folder = out / part
    run_leaderboard(list(scenarios) if scenarios is not None else test_scenarios(), list(seeds), policies, folder,
                    workers=workers, resume=resume, force=not resume and folder.exists() and any(folder.iterdir()),
                    ray=ray)


def score_table(*results_csv: Path) -> dict[str, dict[str, float]]:
    """``{policy: {scenario: mean score over the episode seeds}}`` from leaderboards' results.csv (a policy
    in several, the reference, must have the same runs in each: scores within 1e-9 relative, the last bits
    that numpy's vector routines leave different between CPUs; the first file's score is kept)."""
    acc: dict[str, dict[str, list[float]]] = {}
    seen: dict[tuple[str, str, str], float] = {}
    from apc_env.app.results import read_results_csv

    for path in results_csv:
        for r in read_results_csv(path):
            key = (r["policy"], r["scenario"], r["seed"])
            if key in seen:
                if not math.isclose(seen[key], r["score"], rel_tol=1e-9, abs_tol=1e-12):
                    raise ValueError(f"{path}: {key} scored {r['score']}, elsewhere {seen[key]}")
                continue
            seen[key] = r["score"]
            acc.setdefault(r["policy"], {}).setdefault(r["scenario"], []).append(r["score"])
    return {p: {s: float(np.mean(v)) for s, v in d.items()} for p, d in acc.items()}


def aggregate(table: dict[str, dict[str, float]], names: dict[str, list[str]]) -> dict[str, Any]:
    """IQM, CIs, probabilities of improvement and the difference to the best baseline, per configuration."""
    tasks_all = sorted(next(iter(table.values())).keys() | set().union(*(t.keys() for t in table.values())))
    out: dict[str, Any] = {"bootstrap": bootstrap_backend(), "reps": REPS, "configs": {}, "baselines": {}}

    def matrix(policies: list[str], tasks: list[str]) -> np.ndarray:
        return np.array([[table[p][t] for t in tasks] for p in policies])

    baselines = [b for b in NON_LEARNED if b in table]  # results written before a baseline existed lack it
    for b in baselines:
        m = matrix([b], tasks_all)
        out["baselines"][b] = {"iqm": iqm(m), "mean": float(m.mean()), "tasks": len(tasks_all)}
    for cfg, policies in names.items():
        tasks = [t for t in tasks_all if all(t in table[p] for p in policies)]
        agent = matrix(policies, tasks)
        base = {b: matrix([b], tasks) for b in baselines}
        best = max(baselines, key=lambda b: iqm(base[b]))
        entry = {"runs": len(policies), "tasks": tasks, "iqm": interval(iqm, agent), "mean": interval(np.mean, agent),
                 "best_baseline": best, "per_task_mean": dict(zip(tasks, agent.mean(axis=0).tolist())),
                 "baselines_on_these_tasks": {b: {"iqm": iqm(base[b]), "mean": float(base[b].mean())} for b in baselines}}
        for b in ("ccl_tcl", best):
            entry[f"poi_vs_{b}"] = interval(probability_of_improvement, agent, base[b])
            entry[f"diff_vs_{b}"] = interval(mean_difference, agent - base[b])
        out["configs"][cfg] = entry
    return out


def test_markdown(agg: dict[str, Any], seeds: Sequence[int], where: str = "Held-out test scenarios") -> str:
    def ci(v):
        return f"{v[0]:.1f} [{v[1]:.1f}, {v[2]:.1f}]"

    def ci2(v):
        return f"{v[0]:.2f} [{v[1]:.2f}, {v[2]:.2f}]"

    lines = [f"{where}, episode seeds {', '.join(map(str, seeds))}; a run's score on a scenario is "
             "its mean over those episodes. 95 % CIs: stratified bootstrap over runs (training seeds) within "
             f"scenarios, {agg['reps']} resamples ({agg['bootstrap']}).", "",
             "| configuration | runs x scenarios | IQM [95 % CI] | mean [95 % CI] | P(improve) vs ccl_tcl | best baseline "
             "(IQM there) | P(improve) vs it | mean difference vs it [95 % CI] |", "|---|---|---|---|---|---|---|---|"]
    for cfg, e in agg["configs"].items():
        b = e["best_baseline"]
        lines.append(f"| {cfg} | {e['runs']} x {len(e['tasks'])} | {ci(e['iqm'])} | {ci(e['mean'])} | "
                     f"{ci2(e['poi_vs_ccl_tcl'])} | {b} ({e['baselines_on_these_tasks'][b]['iqm']:.1f}) | "
                     f"{ci2(e[f'poi_vs_{b}'])} | {ci(e[f'diff_vs_{b}'])} |")
    lines += ["", "Baselines on all these scenarios (deterministic: one run each):", "", "| baseline | IQM | mean |",
              "|---|---|---|"]
    for b, e in agg["baselines"].items():
        lines.append(f"| {b} | {e['iqm']:.1f} | {e['mean']:.1f} |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- sample efficiency

LEVEL_THRESHOLDS = (100.0, 125.0, 150.0)
"""The validation scores whose farm steps and wall time the efficiency table reports (100: ``ccl_tcl``)."""


def first_reach(curve: list[dict[str, float]], level: float) -> tuple[float, float] | None:
    """``(env_steps, wall_s)`` of the first evaluation whose score is at or above ``level``, or None."""
    for row in curve:
        if row["score"] >= level:
            return row["env_steps"], row["wall_s"]
    return None


def censored_iqm(values: Sequence[float | None], budgets: Sequence[float]) -> dict[str, Any]:
    """IQM over seeds and its stratified-bootstrap 95 % CI of values where None (not reached) counts as the
    seed's budget (then a lower bound: ``censored``)."""
    filled = np.array([[b if v is None else v] for v, b in zip(values, budgets)], dtype=float)
    point, lo, hi = interval(iqm, filled)
    reached = sum(v is not None for v in values)
    return {"iqm": point, "low": lo, "high": hi, "reached": reached, "runs": len(values),
            "censored": reached < len(values)}


def efficiency(configs: Sequence[Path], labels: Sequence[str] | None = None,
               levels: Sequence[float] = LEVEL_THRESHOLDS) -> dict[str, dict[str, Any]]:
    """Per configuration: the runs' budgets and, per level, the steps and wall time to reach it (see the module
    docstring) per seed and aggregated."""
    out: dict[str, dict[str, Any]] = {}
    for k, cfg in enumerate(configs):
        runs = runs_of(cfg)
        curves_ = [read_curve(r) for r in runs]
        budget_steps = [c[-1]["env_steps"] for c in curves_]
        budget_wall = [c[-1]["wall_s"] for c in curves_]
        entry: dict[str, Any] = {"seeds": [run_config(r).seed for r in runs], "budget_steps": budget_steps,
                                 "budget_wall_s": budget_wall, "final": [model_row(r)["score"] for r in runs],
                                 "best": [max(row["score"] for row in c) for c in curves_], "levels": {}}
        for level in levels:
            hits = [first_reach(c, level) for c in curves_]
            steps = [None if h is None else h[0] for h in hits]
            wall = [None if h is None else h[1] for h in hits]
            entry["levels"][f"{level:g}"] = {"steps": steps, "wall_s": wall,
                                             "steps_iqm": censored_iqm(steps, budget_steps),
                                             "wall_iqm": censored_iqm(wall, budget_wall)}
        out[labels[k] if labels else Path(cfg).name] = entry
    return out


def efficiency_markdown(data: dict[str, dict[str, Any]]) -> str:
    def fmt(e: dict[str, Any], scale: float, unit: str, digits: int) -> str:
        if e["reached"] == 0:
            return "not reached"
        mark = ">= " if e["censored"] else ""
        text = f"{mark}{e['iqm'] / scale:.{digits}f} [{e['low'] / scale:.{digits}f}, {e['high'] / scale:.{digits}f}]{unit}"
        return text + (f" ({e['reached']}/{e['runs']} seeds)" if e["censored"] else "")

    levels = list(next(iter(data.values()))["levels"])
    head = "| configuration | seeds | budget (farm steps) | " + " | ".join(
        f"farm steps to {lv} (M) | wall time to {lv} (min)" for lv in levels) + " | the kept network's score per seed |"
    lines = [head, "|" + "---|" * (4 + 2 * len(levels))]
    for label, d in data.items():
        cells = [label, str(len(d["seeds"])), f"{max(d['budget_steps']):,.0f}"]
        for lv in levels:
            e = d["levels"][lv]
            cells += [fmt(e["steps_iqm"], 1e6, "", 2), fmt(e["wall_iqm"], 60.0, "", 1)]
        cells.append(", ".join(f"{v:.1f}" for v in d["final"]))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- paired comparison per tier

def read_rows(*results_csv: Path) -> dict[tuple[str, str, int], dict[str, Any]]:
    """``{(policy, scenario, seed): {"score", "tier", "group"}}`` of leaderboards' results.csv (the first file's
    row of a repeated key is kept; the scores of a repeat must agree as in :func:`score_table`)."""
    out: dict[tuple[str, str, int], dict[str, Any]] = {}
    from apc_env.app.results import read_results_csv

    for path in results_csv:
        for r in read_results_csv(path):
            key = (r["policy"], r["scenario"], r["seed"])
            if key in out:
                if not math.isclose(out[key]["score"], r["score"], rel_tol=1e-9, abs_tol=1e-12):
                    raise ValueError(f"{path}: {key} scored {r['score']}, elsewhere {out[key]['score']}")
                continue
            out[key] = {"score": r["score"], "tier": r["tier"], "group": r["group"]}
    return out


def paired_by_tier(rows: dict[tuple[str, str, int], dict[str, Any]], agents: Sequence[str], base: str,
                   ceiling: str | None = None, group: str = "test") -> dict[str, dict[str, Any]]:
    """Per tier and ``overall``: agent minus ``base`` on the same scenario and episode seed over every run of
    ``agents`` (mean, stratified-bootstrap 95 % CI: differences resampled within each scenario), the
    scenarios and episodes it covers, and with ``ceiling`` the ceiling minus ``base`` (same episodes) and the
    fraction of that gap the agents close."""
    scenarios = sorted({s for (p, s, _), r in rows.items() if p == base and r["group"] == group})
    tiers: dict[str, list[str]] = {}
    for sc in scenarios:
        tier = next(r["tier"] for (p, s, _), r in rows.items() if p == base and s == sc)
        tiers.setdefault(tier, []).append(sc)
    tiers["overall"] = scenarios
    out: dict[str, dict[str, Any]] = {}
    for tier, names in tiers.items():
        columns, ceil, used = [], [], []
        for sc in names:
            seeds = sorted(seed for (p, s, seed) in rows if p == base and s == sc)
            if not all((a, sc, seed) in rows for a in agents for seed in seeds):
                continue  # a policy that cannot act there (a single-agent policy on another layout)
            columns.append([rows[(a, sc, seed)]["score"] - rows[(base, sc, seed)]["score"]
                            for a in agents for seed in seeds])
            used.append(sc)
            if ceiling is not None:
                ceil.extend(rows[(ceiling, sc, seed)]["score"] - rows[(base, sc, seed)]["score"] for seed in seeds)
        if not columns:
            continue
        d = np.array(columns).T  # (runs x seeds, scenarios): rows resampled within each scenario
        point, lo, hi = interval(np.mean, d)
        entry = {"scenarios": used, "episodes": int(d.size), "diff": [point, lo, hi],
                 "positive_fraction": float(np.mean(d > 0))}
        if ceiling is not None:
            gap = float(np.mean(ceil))
            entry["ceiling_minus_base"] = gap
            entry["gap_closed"] = point / gap if gap > 0 else float("nan")
        out[tier] = entry
    return out


def paired_markdown(data: dict[str, dict[str, Any]], agent: str, base: str, ceiling: str | None) -> str:
    head = f"| tier | scenarios | episodes | {agent} minus {base} [95 % CI] | share of episodes above |"
    sep = "|---|---|---|---|---|"
    if ceiling is not None:
        head += f" {ceiling} minus {base} | fraction of the gap closed |"
        sep += "---|---|"
    lines = [head, sep]
    for tier, e in data.items():
        d = e["diff"]
        line = (f"| {tier} | {len(e['scenarios'])} | {e['episodes']} | {d[0]:+.2f} [{d[1]:+.2f}, {d[2]:+.2f}] | "
                f"{e['positive_fraction']:.2f} |")
        if ceiling is not None:
            line += f" {e['ceiling_minus_base']:+.2f} | {e['gap_closed']:.3f} |"
        lines.append(line)
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- conditions outside training

def parse_condition(words: Sequence[str]) -> tuple[str, dict[str, Any]]:
    """``(scenario, overrides)`` of ``["test_easy_fast", "wind_speed_m_s=18", ...]`` (values read as YAML)."""
    import yaml

    if not words:
        raise ValueError("--condition: give a scenario and optional KEY=VALUE overrides")
    overrides = {}
    for w in words[1:]:
        key, sep, value = w.partition("=")
        if not sep or not key:
            raise ValueError(f"--condition {' '.join(words)}: expected KEY=VALUE, got {w!r}")
        overrides[key] = yaml.safe_load(value)
    return words[0], overrides


def _blocked_factory(ps: Any, n_seeds: int) -> Any:
    """A factory of ``ps``'s policy for :func:`evaluate_together` whose network acts in blocks of one
    scenario's seeds (``block_farms``), as the leaderboard's runs do, carrying the spec's name and env
    keywords."""

    def factory(layout: Any) -> Any:
        policy = ps(layout)
        if hasattr(policy, "block_farms"):
            policy.block_farms = n_seeds
        return policy

    factory.__name__ = ps.name
    factory.env_kwargs = ps.env_kwargs
    return factory


def shifted(policies: Sequence[str], conditions: Sequence[tuple[str, dict[str, Any]]], seeds: Sequence[int],
            base: str) -> list[dict[str, Any]]:
    """Every policy's primary score on each condition (a scenario with overrides, e.g. a wind speed outside
    the training range) and episode seed, and each policy minus ``base`` on the same episodes (mean over the
    seeds, bootstrap 95 % CI over them). Each policy runs the conditions of one layout and episode length as
    one batch (:func:`apc_env.evaluation.evaluate_together`, its network on blocks of one condition's seeds),
    in the env keywords it carries; the reference ``ccl_tcl`` likewise, in the default env."""
    from apc_env.app.specs import parse_spec
    from apc_env.evaluation import evaluate_together
    from apc_env.scenario import load_scenario
    from apc_env.scoring import REFERENCE_POLICY, Anchor, score

    from agents.runner import batch_groups

    scs = [load_scenario(name, **overrides) for name, overrides in conditions]
    keys = list(range(len(scs)))

    def run(spec: str) -> list[np.ndarray | list[dict[str, Any]]]:
        factory = _blocked_factory(parse_spec(spec), len(seeds))
        out: list[Any] = [None] * len(scs)
        for group in batch_groups(keys, scs):
            for k, results in zip(group, evaluate_together(factory, [scs[k] for k in group], list(seeds))):
                out[k] = [r.metrics for r in results]
        return out

    anchors = [Anchor.from_runs(m) for m in run(REFERENCE_POLICY)]
    scores = {p: [np.array([score(m, a) for m in ms]) for ms, a in zip(run(p), anchors)]
              for p in [base, *[q for q in policies if q != base]]}
    out = []
    for k, (name, overrides) in enumerate(conditions):
        row = {"scenario": name, "overrides": overrides, "scores": {p: v[k].tolist() for p, v in scores.items()},
               "diff": {}}
        for p, v in scores.items():
            if p != base:
                row["diff"][p] = list(interval(np.mean, (v[k] - scores[base][k])[:, None]))
        out.append(row)
    return out


def shifted_markdown(rows: list[dict[str, Any]], base: str) -> str:
    policies = list(rows[0]["diff"])
    lines = ["| condition | " + f"{base} | " + " | ".join(f"{p} minus {base} [95 % CI]" for p in policies) + " |",
             "|---|---|" + "---|" * len(policies)]
    for r in rows:
        cond = r["scenario"] + ("".join(f", {k} = {v}" for k, v in r["overrides"].items()))
        cells = [cond, f"{np.mean(r['scores'][base]):.1f}"]
        cells += [f"{d[0]:+.1f} [{d[1]:+.1f}, {d[2]:+.1f}]" for d in (r["diff"][p] for p in policies)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- the residual a thrust feedback asks for

def feedback_residual(gain_w_per_n: float, scenarios: Sequence[str], seeds: Sequence[int],
                      base: str = "teq_ccl_ff") -> dict[str, np.ndarray]:
    """``{scenario: |residual| (W) of every turbine in service and step}`` of ``base`` plus a fixed zero-sum thrust
    feedback, demand_i = base_i + g (mean F - F_i) on the measured thrusts F of the turbines in service, run in
    closed loop on ``scenarios`` x ``seeds``: the correction a residual agent needs room for to act as that
    feedback (the feedback unbounded, its demands clipped to [0, P_rated] by the env)."""
    from apc_env.envs.observation import action_to_demand
    from apc_env.evaluation import evaluate_together
    from baselines import make_baseline

    seen: dict[str, list[np.ndarray]] = {s: [] for s in scenarios}
    n = len(seeds)

    class Feedback:
        name = f"{base}_feedback"

        def __init__(self, layout: Any) -> None:
            self.base = make_baseline(base, layout)
            self.layout = layout

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            action, state = self.base.predict(obs, state=state, episode_start=episode_start, deterministic=True)
            m = self.layout.decode(obs)
            on = m["in_service"] > 0.5
            thrust = m["thrust_n"]
            mean = np.where(on, thrust, 0.0).sum(axis=1, keepdims=True) / np.maximum(on.sum(axis=1, keepdims=True), 1)
            residual = np.where(on, gain_w_per_n * (mean - thrust), 0.0)
            for j, sc in enumerate(scenarios):
                part = residual[j * n:(j + 1) * n]
                seen[sc].append(np.abs(part[on[j * n:(j + 1) * n]]))
            out = np.clip(action + 2.0 * residual / self.layout.rated_power_w, -1.0, 1.0).astype(np.float32)
            rows = np.ones(len(out), bool)  # the base is told what was applied (teq_tfb's echo, teq_ccl_aw's model)
            first = rows if episode_start is None else np.asarray(episode_start, bool).reshape(-1)
            state = self.base.record_applied(state, action_to_demand(out, self.layout.rated_power_w), rows, first)
            return out, state

    evaluate_together(Feedback, list(scenarios), list(seeds))
    return {sc: np.concatenate(v) for sc, v in seen.items()}


def feedback_residual_markdown(data: dict[float, dict[str, np.ndarray]]) -> str:
    lines = ["| gain (W/N) | scenario | median (kW) | 95th percentile (kW) | 99th percentile (kW) | max (kW) | "
             "share above 100 kW |", "|---|---|---|---|---|---|---|"]
    for gain, per in data.items():
        for sc, v in per.items():
            p50, p95, p99 = np.percentile(v, [50, 95, 99]) / 1e3
            lines.append(f"| {gain:g} | {sc} | {p50:.0f} | {p95:.0f} | {p99:.0f} | {v.max() / 1e3:.0f} | "
                         f"{np.mean(v > 1e5):.2f} |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- the test set, batched

def batched_test_rows(specs: Sequence[str], scenarios: Sequence[str], seeds: Sequence[int],
                      reference_rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Leaderboard rows (``policy, scenario, seed``, provenance, ``score`` and the metrics) of agents on
    ``scenarios`` x ``seeds``: each agent runs the scenarios of one layout and episode length as one batch
    (:func:`apc_env.evaluation.evaluate_together`, its network on blocks of one scenario's seeds: the runs of
    evaluating each scenario alone, bitwise), in the env keywords it carries; scored against
    ``reference_rows``, the reference's (``ccl_tcl``) leaderboard rows on the same episodes (the committed
    ``docs/results/leaderboard.csv``'s, or a fresh leaderboard's). One policy call per control step for a
    whole group is what makes this affordable on a loaded machine: the leaderboard steps each
    (policy, scenario) pair apart."""
    from apc_env.app.results import add_scores
    from apc_env.app.specs import parse_spec
    from apc_env.evaluation import evaluate_together
    from apc_env.scenario import load_scenario
    from apc_env.scoring import REFERENCE_POLICY

    from agents.runner import batch_groups

    loaded = {sc.name: sc for sc in (load_scenario(name) for name in scenarios)}
    ref = [dict(r) for r in reference_rows if r["policy"] == REFERENCE_POLICY and r["scenario"] in loaded
           and int(r["seed"]) in set(seeds)]
    missing = {(n, s) for n in loaded for s in seeds} - {(r["scenario"], int(r["seed"])) for r in ref}
    if missing:
        raise ValueError(f"reference rows: no {REFERENCE_POLICY} run of {sorted(missing)[0]}")
    rows: list[dict[str, Any]] = []
    for spec in specs:
        factory = _blocked_factory(parse_spec(spec), len(seeds))
        for group in batch_groups(list(loaded), list(loaded.values())):
            together = evaluate_together(factory, [loaded[n] for n in group], list(seeds))
            for name, results in zip(group, together):
                for r in results:
                    rows.append({"policy": factory.__name__, "scenario": name, "seed": r.seed, **r.meta, **r.metrics})
    for r in ref:
        for k, v in r.items():
            if k not in ("policy", "scenario", "tier", "group", "env_id", "version", "suite", "scenario_hash",
                         "score_version", "backend", "numba_version"):
                r[k] = int(v) if k == "seed" else None if v in (None, "") else float(v)
    return [r for r in add_scores([*ref, *rows]) if r["policy"] != REFERENCE_POLICY]


# ---------------------------------------------------------------------------- command line

def _report(text: str, table: Path | None, data: Any = None, json_path: Path | None = None) -> None:
    """A report's markdown on stdout and, if asked, in ``table``; its data as JSON in ``json_path``."""
    print(text)
    if table:
        write_atomic(table, text)
    if json_path:
        write_atomic(json_path, json.dumps(data, indent=1) + "\n")


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m apc_env.app.agents_report", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("curves", help="learning curves on the validation scenarios")
    p.add_argument("configs", nargs="+", type=Path, help="configuration folders of runs (or single runs)")
    p.add_argument("--labels", nargs="*", default=None)
    p.add_argument("--out", type=Path, required=True, help="PNG to write")
    p.add_argument("--table", type=Path, default=None, help="also write the numbers (markdown)")
    p.add_argument("--levels", type=Path, default=Path("models/val_baselines.json"),
                   help="cache of the baselines' validation scores")
    p.add_argument("--title", default="Primary score on the validation scenarios during training")
    p = sub.add_parser("test", help="IQM and CIs on the held-out test scenarios")
    p.add_argument("configs", nargs="+", type=Path)
    p.add_argument("--out", type=Path, required=True, help="leaderboard folder (results.csv) and test_results.md")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--part", choices=("baselines", "agents", "aggregate"), default=None,
                   help="run only this part (default: the baselines if not yet run, the agents, then the aggregate)")
    p.add_argument("--summary", type=Path, default=None, help="also write the markdown table here")
    p = sub.add_parser("efficiency", help="farm steps and wall time to reach validation levels (IQM, CIs)")
    p.add_argument("configs", nargs="+", type=Path, help="configuration folders of runs (or single runs)")
    p.add_argument("--labels", nargs="*", default=None)
    p.add_argument("--levels", type=float, nargs="+", default=list(LEVEL_THRESHOLDS))
    p.add_argument("--table", type=Path, default=None, help="also write the markdown table here")
    p.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    p = sub.add_parser("compare", help="a configuration minus a baseline per tier, paired on the episodes")
    p.add_argument("results", nargs="+", type=Path, help="leaderboards' results.csv")
    p.add_argument("--agent", required=True, help="the configuration: its runs are the policies NAME_seed*")
    p.add_argument("--base", default="teq_ccl_ff", help="the baseline (default teq_ccl_ff)")
    p.add_argument("--ceiling", default=None, help="a ceiling policy of the results (e.g. search)")
    p.add_argument("--group", default="test", help="the scenarios' group (default test)")
    p.add_argument("--table", type=Path, default=None, help="also write the markdown table here")
    p = sub.add_parser("shifted", help="policies against a baseline on conditions outside the training scenarios")
    p.add_argument("policies", nargs="+", help="baselines' names or agents' paths (NAME=PATH)")
    p.add_argument("--condition", nargs="+", action="append", required=True, metavar="SCENARIO [KEY=VALUE ...]",
                   help="a scenario and overrides (repeatable), e.g. --condition test_easy_fast wind_speed_m_s=18")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--base", default="teq_ccl_ff")
    p.add_argument("--table", type=Path, default=None)
    p.add_argument("--json", type=Path, default=None)
    p = sub.add_parser("feedback-residual", help="the residual a fixed thrust feedback on a baseline asks for")
    p.add_argument("--gains", type=float, nargs="+", default=[20.0, 40.0], help="feedback gains, W/N")
    p.add_argument("--scenarios", nargs="+", default=["val_easy", "val_ccl_saturates", "val_tcl_saturates", "val_field"])
    p.add_argument("--seeds", type=int, nargs="+", default=[10000, 10001, 10002])
    p.add_argument("--base", default="teq_ccl_ff")
    p.add_argument("--table", type=Path, default=None)
    p = sub.add_parser("test-batched", help="agents on the test scenarios, one batch per layout, scored against "
                                             "committed reference rows")
    p.add_argument("agents", nargs="+", help="agents' paths (NAME=PATH)")
    p.add_argument("--reference", type=Path, default=Path("docs/results/leaderboard.csv"),
                   help="leaderboard rows holding the reference's runs (default: the committed leaderboard)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--scenarios", nargs="+", default=None, help="default: every test scenario")
    p.add_argument("--out", type=Path, required=True, help="results.csv to write")
    ns = parser.parse_args(argv)
    if ns.command == "test-batched":
        from apc_env.app.results import read_results_csv, write_results_csv

        reference = read_results_csv(ns.reference)
        rows = batched_test_rows(ns.agents, ns.scenarios or test_scenarios(), ns.seeds, reference)
        write_results_csv(rows, ns.out)
        print(f"{ns.out}: {len(rows)} runs")
        return
    if ns.command == "feedback-residual":
        data = {g: feedback_residual(g, ns.scenarios, ns.seeds, ns.base) for g in ns.gains}
        text = (f"|residual| of {ns.base} plus a fixed thrust feedback g (mean F - F_i), every turbine in service and "
                f"control step, seeds {', '.join(map(str, ns.seeds))}.\n\n" + feedback_residual_markdown(data))
        _report(text, ns.table)
        return
    if ns.command == "shifted":
        try:
            conditions = [parse_condition(c) for c in ns.condition]
        except ValueError as err:
            parser.error(str(err))
        rows = shifted(ns.policies, conditions, ns.seeds, ns.base)
        text = (f"Episode seeds {', '.join(map(str, ns.seeds))}; 95 % CIs: bootstrap over the seeds of the paired "
                f"differences ({bootstrap_backend()}).\n\n" + shifted_markdown(rows, ns.base))
        _report(text, ns.table, rows, ns.json)
        return
    if ns.command == "efficiency":
        data = efficiency(ns.configs, ns.labels, ns.levels)
        _report(efficiency_markdown(data), ns.table, data, ns.json)
        return
    if ns.command == "compare":
        rows = read_rows(*ns.results)
        agents = sorted({p for (p, _, _) in rows if p.startswith(f"{ns.agent}_seed")})
        if not agents:
            parser.error(f"--agent {ns.agent}: no policy {ns.agent}_seed* in the results")
        data = paired_by_tier(rows, agents, ns.base, ns.ceiling, ns.group)
        text = (f"{', '.join(agents)} against {ns.base}, {ns.group} scenarios; 95 % CIs: stratified bootstrap of the "
                f"paired differences within scenarios, {REPS} resamples ({bootstrap_backend()}).\n\n"
                + paired_markdown(data, ns.agent, ns.base, ns.ceiling))
        _report(text, ns.table)
        return
    if ns.command == "curves":
        data = curves(ns.configs, ns.labels)
        levels = baseline_levels(ns.configs, ns.levels)
        print(plot_curves(data, levels, ns.out, ns.title))
        text = curves_table(data) + "\nBaselines on the same episodes: " + ", ".join(
            f"{k} {v:.1f}" for k, v in levels.items()) + "\n"
        print(text)
        agg = validation_aggregate(ns.configs, ns.levels)
        seeds = run_config(runs_of(ns.configs[0])[0]).eval_seeds
        kept = test_markdown(agg, seeds, "Validation scenarios, the evaluation of the network each run keeps (its last, "
                                         "or its selected one)")
        text += "\n" + kept
        print(kept)
        if ns.table:
            write_atomic(ns.table, text)
    else:
        if ns.part in (None, "baselines") and not (ns.part is None and (ns.out / "baselines" / "results.csv").is_file()):
            run_test_leaderboard(ns.configs, ns.out, ns.seeds, ns.workers, ns.resume, "baselines")
        if ns.part in (None, "agents"):
            run_test_leaderboard(ns.configs, ns.out, ns.seeds, ns.workers, ns.resume, "agents")
        if ns.part not in (None, "aggregate"):
            return
        names = agent_names(ns.configs)[0]
        agg = aggregate(score_table(ns.out / "baselines" / "results.csv", ns.out / "agents" / "results.csv"), names)
        write_atomic(ns.out / "aggregate.json", json.dumps(agg, indent=1) + "\n")
        text = test_markdown(agg, ns.seeds)
        print(text)
        if ns.summary:
            write_atomic(ns.summary, text)


if __name__ == "__main__":
    main()
