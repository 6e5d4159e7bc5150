"""``apc-bench sweep``: one training run per (training seed, grid point), run by Ray Tune, then the IQM table.

A sweep is a plan (this module, no Ray) and its trials (:func:`apc_env.app.ray_backend.run_trials`,
Ray Tune). Each trial calls the project's own training entry point, :func:`agents.train.train`,
into a run folder of its own, so every run keeps what ``apc-bench train`` writes (config,
checkpoints, evaluations, TensorBoard logs, the final model)::

    out/
      sweep.json                 the plan: algo, base config, grid, seeds, total steps (what --resume must match)
      configs/LABEL.yaml         the base config with one grid point applied
      LABEL/seedS/               a run folder (agents.runner), one per trial
      tune/                      Ray Tune's own experiment folder
      report/                    the leaderboard of the runs and test_results.md (apc_env.app.agents_report)

``LABEL`` is the algorithm's name, then ``_key-value`` per grid key (a plain name). With
``resume`` a trial whose run folder holds a run continues it from its latest checkpoint
(:func:`agents.train.train` with ``resume=True``; a finished run is not trained again),
and the others start; without it the folder must be new or empty.
"""

from __future__ import annotations

import itertools
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..safeio import write_atomic
from .specs import PLAIN_NAME

__all__ = ["SweepInterrupted", "Trial", "check_sweep", "parse_grid", "run_sweep"]

PLAN_FILE = "sweep.json"


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep (Ray Tune stops its trials): ``finished`` of ``total`` runs are complete."""

    def __init__(self, finished: int, total: int, out: Path) -> None:
        super().__init__(f"{finished} of {total} runs finished")
        self.finished, self.total, self.out = finished, total, out


@dataclass(frozen=True)
class Trial:
    """One training run of a sweep."""

    label: str
    seed: int
    config: str
    """the config file of its grid point (absolute path)"""
    run_dir: str
    """its run folder (absolute path)"""
    algo: str
    total_steps: int | None

    @property
    def resume(self) -> bool:
        """Whether its run folder already holds a run (then the trial continues it)."""
        return (Path(self.run_dir) / "config.yaml").is_file()


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``["key=v1,v2", ...]`` -> ``{key: [v1, v2]}``, values read as YAML (ValueError, one line, for a bad one)."""
    import yaml

    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not key or not values:
            raise ValueError(f"--grid: expected KEY=V1,V2,..., got {item!r}")
        if key in grid:
            raise ValueError(f"--grid: {key} given twice")
        try:
            parsed = [yaml.safe_load(v) for v in values.split(",")]
        except yaml.YAMLError:
            raise ValueError(f"--grid: {key}: cannot read the values {values!r}") from None
        if len({json.dumps(v, sort_keys=True) for v in parsed}) != len(parsed):
            raise ValueError(f"--grid: {key}: a value is given twice")
        grid[key] = parsed
    return grid


def _label(algo: str, point: dict[str, Any]) -> str:
    """The folder name of a grid point: ``ppo`` or ``ppo_learning_rate-0.001_n_steps-64``."""
    parts = [algo] + [f"{k}-{json.dumps(v) if not isinstance(v, str) else v}" for k, v in point.items()]
    label = re.sub(r"[^A-Za-z0-9_.-]", "-", "_".join(parts))
    if not PLAIN_NAME.fullmatch(label + "_seed0000"):
        raise ValueError(f"--grid: the run name {label!r} is too long for a policy name: use fewer grid keys")
    return label


def _write_point_config(base: Path, point: dict[str, Any], path: Path) -> None:
    """The base config with the grid point's values (the env-id block's keys) written to ``path``."""
    import yaml

    from agents.config import ENV_ID, read_yaml

    data = read_yaml(base)
    if not isinstance(data, dict) or not isinstance(data.get(ENV_ID), dict):
        raise ValueError(f"--config {base}: not an agent config (needs an {ENV_ID!r} block)")
    for key, value in point.items():
        if key not in data[ENV_ID]:
            raise ValueError(f"--grid: {key} is not a hyperparameter of {base} (keys: {', '.join(data[ENV_ID])})")
        data[ENV_ID][key] = value
    write_atomic(path, yaml.safe_dump(data, sort_keys=False))


def _plan(algo: str, config: Path, seeds: list[int], grid: dict[str, list[Any]], total_steps: int | None) -> dict[str, Any]:
    return {"algo": algo, "config": str(config.resolve()), "config_text": config.read_text(), "seeds": seeds,
            "grid": grid, "total_steps": total_steps}


def _check_out(out: Path, plan: dict[str, Any], resume: bool) -> None:
    """The output folder against ``resume`` (ValueError before any work)."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: an existing file, not a folder")
    entries = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    if not resume:
        if entries:
            raise ValueError(f"--out {out} is not empty ({entries[0]}{', ...' if len(entries) > 1 else ''}): add "
                             "--resume to continue the sweep there, or give another folder")
        return
    saved_path = out / PLAN_FILE
    if not saved_path.is_file():
        raise ValueError(f"--resume: {out} holds no sweep to resume (no {PLAN_FILE}): drop --resume")
    try:
        saved = json.loads(saved_path.read_text())
    except ValueError:
        raise ValueError(f"--resume: {saved_path} is not readable JSON") from None
    differ = [k for k in plan if saved.get(k) != plan[k]]
    if differ:
        raise ValueError(f"--resume: {out} was a sweep with another {differ[0]} (see {saved_path}): give the same "
                         "algo, config, seeds, grid and total steps, or another --out")


def check_sweep(algo: str, config: str | Path, seeds: list[int], grid_items: list[str], out: str | Path,
                total_steps: int | None = None, resume: bool = False) -> tuple[dict[str, Any], list[Trial]]:
    """Every check of a sweep before any work (ValueError, one line); ``(plan, trials)``.

    The point configs are written to a staging folder here to be checked by the training's
    own checks (:func:`agents.train.check_run`: the config, the overrides, each run folder).
    """
    import tempfile

    from agents.config import resolve_config_path
    from agents.train import check_run

    from ..evaluation import check_seeds

    seeds = check_seeds(seeds)
    base = resolve_config_path(config)
    grid = parse_grid(grid_items)
    out = Path(out).resolve()
    plan = _plan(algo, base, seeds, grid, total_steps)
    _check_out(out, plan, resume)
    points = [dict(zip(grid, values)) for values in itertools.product(*grid.values())] or [{}]
    trials = []
    with tempfile.TemporaryDirectory() as tmp:
        for point in points:
            label = _label(algo, point)
            staged = Path(tmp) / f"{label}.yaml"
            _write_point_config(base, point, staged)
            for seed in seeds:
                run_dir = out / label / f"seed{seed}"
                trial = Trial(label, seed, str(out / "configs" / f"{label}.yaml"), str(run_dir), algo, total_steps)
                try:
                    check_run(algo, staged, run_dir, total_steps, seed, resume and trial.resume)
                except ValueError as err:
                    where = f"{base} with {point}" if point else str(base)
                    raise ValueError(str(err).replace(str(staged), where)) from None
                trials.append(trial)
    labels = [t.label for t in trials]
    if len(set(labels)) * len(seeds) != len(labels):
        raise ValueError("--grid: two grid points would share a run folder name: give distinct values")
    return plan, trials


def run_sweep(algo: str, config: str | Path, seeds: list[int], grid_items: list[str], out: str | Path, *,
              address: str = "local", workers: int = 2, total_steps: int | None = None, resume: bool = False,
              report_scenarios: list[str] | None = None, report_seeds: list[int] | None = None,
              report: bool = True) -> dict[str, Any]:
    """Run the sweep on Ray (Tune), then, with ``report``, the leaderboard of its runs on the test scenarios
    (or ``report_scenarios``) on Ray too, and the IQM / CI table (``out/report/test_results.md``).

    Returns ``{"trials": [...], "report": path or None}``. Raises :class:`SweepInterrupted` when a
    trial did not finish (a Ctrl-C: Ray Tune stops the trials, their run folders keep their checkpoints).
    """
    from . import ray_backend

    plan, trials = check_sweep(algo, config, seeds, grid_items, out, total_steps, resume)
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / PLAN_FILE, json.dumps(plan, indent=1) + "\n")
    grid = plan["grid"]
    points = [dict(zip(grid, values)) for values in itertools.product(*grid.values())] or [{}]
    for point in points:
        _write_point_config(Path(plan["config"]), point, out / "configs" / f"{_label(algo, point)}.yaml")
    with ray_backend.cluster(address, workers):
        finished = ray_backend.run_trials(trials, out / "tune", resume)
        done = sum(bool(t["finished"]) for t in finished)
        if done < len(trials):  # Tune ends its run on a Ctrl-C and returns the trials it stopped
            raise SweepInterrupted(done, len(trials), out)
        path = _report(out, sorted({t.label for t in trials}), report_scenarios, report_seeds, address,
                       workers) if report else None
    return {"trials": finished, "report": path}


def _report(out: Path, labels: list[str], scenarios: list[str] | None, seeds: list[int] | None, address: str,
            workers: int) -> Path:
    """The runs' leaderboard (and the non-learned baselines') and the IQM table, :mod:`apc_env.app.agents_report`."""
    from .agents_report import aggregate, agent_names, run_test_leaderboard, score_table, test_markdown

    configs = [out / label for label in labels]
    seeds = list(seeds if seeds is not None else (0, 1, 2, 3, 4))
    report = out / "report"
    for part in ("baselines", "agents"):
        run_test_leaderboard(configs, report, seeds, workers, False, part, scenarios=scenarios, ray=address)
    agg = aggregate(score_table(report / "baselines" / "results.csv", report / "agents" / "results.csv"),
                    agent_names(configs)[0])
    write_atomic(report / "aggregate.json", json.dumps(agg, indent=1) + "\n")
    where = "Held-out test scenarios" if scenarios is None else "Scenarios " + ", ".join(Path(s).stem for s in scenarios)
    text = test_markdown(agg, seeds, where)
    write_atomic(report / "test_results.md", text)
    print(text)
    return report / "test_results.md"
