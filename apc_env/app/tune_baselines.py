"""Tune a baseline's parameters on the validation scenarios: a staged grid search anyone can rerun.

``python -m apc_env.app.tune_baselines configs/tuning/teq_tfb.yaml --out tuning/teq_tfb``
reads a grid (strict YAML, :class:`TuningGrid`) and searches it stage by stage: each stage
evaluates every combination of its values with the best of the earlier stages fixed (a
coordinate-wise grid search). A candidate's objective is its **paired score difference to a
reference policy** (``teq_ccl_ff``): the primary score of each run (anchored on ``ccl_tcl``'s
runs of the same scenario and seeds, as the leaderboard scores) minus the reference's score
on the same scenario and seed, averaged over the seeds of each scenario and then over the
scenarios, so that every tier weighs the same.

Only validation scenarios (``group: validation``) can be tuned on: a held-out test scenario
is refused. A grid may also name a validation scenario with its measurement model replaced
(``{scenario: val_field, name: val_field_exact, measurement: {...}}``): the same wind, farm,
reference and seeds, the turbine measurements current.

All candidates of a stage run together, ``batch`` candidates per vector env (every scenario
and seed of a candidate in one batch of rows, one ``predict`` per step for all of them); the
baselines' rows do not depend on one another, so each run is what it would be alone.
Writes ``DIR/results.csv`` (one row per candidate and scenario: the parameters, the mean
score, the mean paired difference and the mean of the metrics the score reads) and
``DIR/best.yaml`` (the chosen parameters), and prints each stage's ranking.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..evaluation import check_seeds, evaluate_together
from ..scenario import Scenario, load_scenario
from ..scoring import GATE_METRIC, LOAD_TERMS, REFERENCE_POLICY, TRACKING_METRIC, Anchor, passes_gate, score
from ..strict import read_yaml

__all__ = ["TuningGrid", "load_grid", "run_tuning"]

GRID_KEYS = ("version", "baseline", "reference", "seeds", "scenarios", "base", "stages", "batch")
STAGE_KEYS = ("params", "scenarios")
REPORTED = (TRACKING_METRIC, GATE_METRIC, *(t.metric for t in LOAD_TERMS))


@dataclass(frozen=True)
class TuningGrid:
    """A staged grid: the baseline to tune, the reference it is paired with, scenarios, seeds, base values, stages.

    ``stages`` is a list of (params, scenarios): ``params`` maps a parameter to the values
    tried; ``scenarios`` (None: the grid's) are the scenarios that stage is scored on.
    """

    baseline: str
    reference: str
    seeds: tuple[int, ...]
    scenarios: tuple[Scenario, ...]
    base: dict[str, float]
    stages: tuple[tuple[dict[str, tuple[float, ...]], tuple[Scenario, ...] | None], ...]
    batch: int = 8


def _keys(data: Any, allowed: tuple[str, ...], required: tuple[str, ...], where: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(data).__name__}")
    unknown = [k for k in data if k not in allowed]
    if unknown:
        raise ValueError(f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(allowed)})")
    missing = [k for k in required if k not in data]
    if missing:
        raise ValueError(f"{where}: missing key {missing[0]!r}")
    return data


def _scenario(entry: Any, where: str) -> Scenario:
    """A validation scenario by name, or ``{scenario, name, measurement}``: one with its measurement model replaced."""
    if isinstance(entry, str):
        sc = load_scenario(entry)
    else:
        entry = _keys(entry, ("scenario", "name", "measurement"), ("scenario", "name", "measurement"), where)
        base = load_scenario(entry["scenario"])
        data = base.to_dict()
        data["name"], data["measurement"] = entry["name"], entry["measurement"]
        sc = Scenario.from_dict(data, source=where)
    if sc.group != "validation":
        raise ValueError(f"{where}: {sc.name} is a {sc.group} scenario; tune on validation scenarios only "
                         "(the test scenarios are held out)")
    return sc


def load_grid(path: str | Path) -> TuningGrid:
    """The grid of a tuning YAML (ValueError naming the key for anything unknown, missing or out of place)."""
    from baselines import BASELINES

    data = _keys(read_yaml(path, "tuning grid"), GRID_KEYS, GRID_KEYS[:-1], str(path))
    if data["version"] != 1:
        raise ValueError(f"{path}: version: expected 1, got {data['version']!r}")
    for key in ("baseline", "reference"):
        if data[key] not in BASELINES:
            raise ValueError(f"{path}: {key}: unknown baseline {data[key]!r}")
    tunable = tuple(getattr(BASELINES[data["baseline"]], "tunable", ()))
    if not tunable:
        raise ValueError(f"{path}: baseline: {data['baseline']} has no tunable parameters")
    scenarios = tuple(_scenario(e, f"{path}: scenarios[{i}]") for i, e in enumerate(data["scenarios"]))
    base = {str(k): float(v) for k, v in _keys(data["base"], tunable, (), f"{path}: base").items()}
    stages = []
    for i, stage in enumerate(data["stages"]):
        stage = _keys(stage, STAGE_KEYS, ("params",), f"{path}: stages[{i}]")
        params = _keys(stage["params"], tunable, (), f"{path}: stages[{i}].params")
        if not params or any(not isinstance(v, list) or not v for v in params.values()):
            raise ValueError(f"{path}: stages[{i}].params: give each parameter a non-empty list of values")
        own = stage.get("scenarios")
        own = None if own is None else tuple(_scenario(e, f"{path}: stages[{i}].scenarios[{j}]") for j, e in enumerate(own))
        stages.append(({k: tuple(float(x) for x in v) for k, v in params.items()}, own))
    batch = int(data.get("batch", 8))
    if batch < 1:
        raise ValueError(f"{path}: batch: must be at least 1, got {batch}")
    return TuningGrid(data["baseline"], data["reference"], tuple(check_seeds(data["seeds"])), scenarios, base,
                      tuple(stages), batch)


class _Candidates:
    """Several policies in one batch: rows ``[j * rows, (j + 1) * rows)`` are candidate j's."""

    name = "candidates"

    def __init__(self, policies: list[Any], rows: int) -> None:
        self.policies, self.rows = policies, rows

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        actions, states = [], []
        for j, policy in enumerate(self.policies):
            rows = slice(j * self.rows, (j + 1) * self.rows)
            a, s = policy.predict(observation[rows], state=None if state is None else state[j],
                                  episode_start=None if episode_start is None else episode_start[rows])
            actions.append(a)
            states.append(s)
        return np.concatenate(actions), states


def _evaluate(factories: list[Any], scenarios: tuple[Scenario, ...], seeds: tuple[int, ...],
              batch: int) -> list[dict[str, list[dict[str, Any]]]]:
    """Per factory: {scenario name: [metrics per seed]}, ``batch`` factories per vector env."""
    out: list[dict[str, list[dict[str, Any]]]] = []
    by_shape: dict[tuple, list[Scenario]] = {}
    for sc in scenarios:  # evaluate_together needs one layout and episode length per call
        by_shape.setdefault((sc.layout.xy_m().shape, sc.episode_s, sc.control_dt_s), []).append(sc)
    for start in range(0, len(factories), batch):
        chunk = factories[start : start + batch]
        found: list[dict[str, list[dict[str, Any]]]] = [{} for _ in chunk]
        for group in by_shape.values():
            rows = len(group) * len(seeds)
            def factory(layout, chunk=chunk, rows=rows):
                return _Candidates([f(layout) for f in chunk], rows)
            runs = evaluate_together(factory, [sc for _ in chunk for sc in group], seeds)
            for j in range(len(chunk)):
                for i, sc in enumerate(group):
                    found[j][sc.name] = [r.metrics for r in runs[j * len(group) + i]]
        out.extend(found)
    return out


def _score_table(cand: dict[str, list[dict]], ref: dict[str, list[dict]], anchor: dict[str, list[dict]]) -> dict[str, dict]:
    """Per scenario: mean score, mean paired difference to the reference, gate pass rate, mean metrics."""
    table = {}
    for name, runs in cand.items():
        a = Anchor.from_runs(anchor[name])
        mine = np.array([score(m, a) for m in runs])
        theirs = np.array([score(m, a) for m in ref[name]])
        table[name] = {"score": float(mine.mean()), "paired": float((mine - theirs).mean()),
                       "gate_passed": float(np.mean([passes_gate(m) for m in runs])),
                       **{k: float(np.mean([m[k] for m in runs])) for k in REPORTED}}
    return table


def run_tuning(grid: TuningGrid, out_dir: str | Path, progress: bool = True) -> dict[str, float]:
    """Search ``grid`` stage by stage; write ``results.csv`` and ``best.yaml`` in ``out_dir``; return the best values."""
    from baselines import BASELINES, make_baseline

    cls = BASELINES[grid.baseline]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    every = {sc.name: sc for sc in grid.scenarios}
    for _, own in grid.stages:
        every.update({sc.name: sc for sc in own or ()})
    t0 = time.perf_counter()
    fixed = _evaluate([lambda lay: make_baseline(REFERENCE_POLICY, lay), lambda lay: make_baseline(grid.reference, lay)],
                      tuple(every.values()), grid.seeds, 2)
    anchor, ref = fixed
    if progress:
        print(f"references {REFERENCE_POLICY} and {grid.reference}: {time.perf_counter() - t0:.0f} s", flush=True)
    best = dict(grid.base)
    rows: list[dict[str, Any]] = []
    for k, (params, own) in enumerate(grid.stages):
        scenarios = own or grid.scenarios
        names = list(params)
        combos = [dict(best, **dict(zip(names, values))) for values in itertools.product(*params.values())]
        t0 = time.perf_counter()
        results = _evaluate([lambda lay, c=c: cls(lay, **c) for c in combos], scenarios, grid.seeds, grid.batch)
        ranked = []
        for combo, res in zip(combos, results):
            table = _score_table(res, {n: ref[n] for n in res}, {n: anchor[n] for n in res})
            objective = float(np.mean([t["paired"] for t in table.values()]))
            ranked.append((objective, combo, table))
            for name, t in table.items():
                rows.append({"stage": k, **combo, "scenario": name, "objective": objective, **t})
        ranked.sort(key=lambda x: -x[0])
        best = ranked[0][1]
        if progress:
            print(f"stage {k} ({', '.join(names)}; {len(combos)} candidates, {time.perf_counter() - t0:.0f} s):", flush=True)
            for objective, combo, table in ranked[:5]:
                cells = "  ".join(f"{n}: {t['paired']:+.2f}" for n, t in table.items())
                print(f"  {objective:+7.2f}  {', '.join(f'{p}={combo[p]:g}' for p in names)}  |  {cells}", flush=True)
    _write_csv(rows, out / "results.csv")
    (out / "best.yaml").write_text(
        f"# {grid.baseline}: best of the grid, paired with {grid.reference}\n"
        + "".join(f"{k}: {v!r}\n" for k, v in best.items()))
    return best


def _write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m apc_env.app.tune_baselines", description=__doc__.split("\n\n")[0])
    p.add_argument("grid", help="a tuning grid, e.g. configs/tuning/teq_tfb.yaml")
    p.add_argument("--out", default=None, help="output folder (default tuning/<baseline>)")
    ns = p.parse_args(argv)
    grid = load_grid(ns.grid)
    best = run_tuning(grid, ns.out or Path("tuning") / grid.baseline)
    print("best:", ", ".join(f"{k}={v:g}" for k, v in best.items()))


if __name__ == "__main__":  # pragma: no cover
    main()
