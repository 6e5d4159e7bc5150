"""The ``apc-bench`` command line: evaluate, leaderboard, reproduce, train, sweep, convert-model, bench, physics.

Every command is a thin layer over a library function (``apc_env.app.specs.evaluate``,
``apc_env.app.leaderboard.run_leaderboard``, ``apc_env.app.reproduce.run_reproduce``,
``agents.train.cli_train``, ``apc_env.app.sweep.run_sweep``, ``agents.convert.convert``,
``apc_env.app.bench.run_bench``; ``--ray`` runs on Ray, ``apc_env.app.ray_backend``).
Before any work it checks everything the user gave (every path's text, policies and their
files, scenarios, seeds, the memory an evaluation needs, every output path, a run folder's
state) and turns a bad one into one line, ``apc-bench COMMAND: error: ...``, and exit code
2; a message quotes at most a short excerpt of what it read. A model or checkpoint file
refused while working (``agents.safefiles.ModelFileError``), or a result that cannot be
written (``apc_env.safeio.OutputWriteError``: results are written to a temporary file and
renamed, so the previous file is left whole) is the same one line. Ctrl-C ends with exit
code 130 and says what was kept. Tracebacks are for bugs, or for ``--debug``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["build_parser", "main"]

_EPILOG = """\
examples:
  apc-bench evaluate --policy ccl --scenario paper_12.75 --out ccl.json
  apc-bench evaluate --policy ccl_tcl --scenario paper_12.25 --seeds 0 1 2 --out runs.json
  apc-bench evaluate --policy runs/ppo --scenario test_ccl_agc --out ppo.json
  apc-bench leaderboard --out leaderboard/            # every baseline x the test set and the paper's 4, 5 seeds
  apc-bench leaderboard --scenarios paper_13 paper_14 --seeds 0 1 --agents ppo=runs/ppo --out lb/
  apc-bench leaderboard --out leaderboard/ --resume   # after a Ctrl-C: run only what is missing
  apc-bench reproduce --out reproduce/                # the paper's Figs. 2 to 5 and tables
  apc-bench train --algo ppo --config configs/agents/ppo.yaml --out runs/ppo
  apc-bench leaderboard --out lb/ --ray               # the same leaderboard as Ray tasks (the [ray] extra)
  apc-bench sweep --algo ppo --seeds 0 1 2 --grid learning_rate=1e-4,3e-4 --out sweeps/ppo   # Ray Tune
  apc-bench convert-model old/model.zip --out runs/old/model   # an apc-bench 0.1 SB3 zip (trusted only)
  apc-bench bench --quick
  apc-bench physics                                   # physics checks against references
  apc-bench suite                                     # the scenarios: groups, tiers, feasibility margins

Policies by name: uniform, proportional, ccl (the paper's setting case 1), ccl_tcl
(setting case 2, the score's reference: 100), prop_ccl, teq_ccl, teq_ccl_ff, ccl_tcl_ff, dec_ccl and the
privileged oracle (ranked apart); a trained agent by the path of its run folder (or its
model/ folder). Scenarios by name (apc-bench suite lists them: paper_*, test_*, val_*,
train_*) or a YAML path. Run 'apc-bench COMMAND --help' for a command's
options; --debug shows a traceback for an error.
"""


class UsageError(Exception):
    """A user error found by the CLI: printed as one line, exit code 2 (the cause is kept for --debug)."""


def _fail(message: str, cause: BaseException | None = None) -> None:
    raise UsageError(message) from cause


def _checked(fn, *args: Any, prefix: str = "", **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)``, its ValueError or MemoryError (a user error found before work: a bad input, or
    one too large for this machine, :func:`apc_env.core.check_memory`) turned into a UsageError."""
    try:
        return fn(*args, **kwargs)
    except (ValueError, MemoryError) as err:
        _fail(f"{prefix}{err}", err)


def _seed_list(values: Sequence[int]) -> list[int]:
    from ..evaluation import check_seeds

    return _checked(check_seeds, values, prefix="--")


def _parse_override(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with VALUE read as strict YAML (numbers, lists: :func:`apc_env.strict.parse_yaml`),
    e.g. ``episode_s=100``; a UsageError otherwise (one line, like every other check)."""
    from ..safeio import excerpt
    from ..strict import parse_yaml

    if "=" not in text:
        _fail(f"--set: expected KEY=VALUE, got {excerpt(repr(text), 60)}")
    key, value = text.split("=", 1)
    return key.strip(), _checked(parse_yaml, value, excerpt(key.strip(), 40), prefix="--set: ")


def _baseline_names(on_request: bool = True) -> list[str]:
    """The baselines' names, from their one owner (``baselines.BASELINES``); ``on_request=False`` leaves out
    those the default leaderboard does not run."""
    from baselines import BASELINES

    return [n for n, cls in BASELINES.items() if on_request or not getattr(cls, "on_request", False)]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``apc-bench`` (one subparser per command)."""
    parser = argparse.ArgumentParser(
        prog="apc-bench",
        description="apc-bench: active power control of a waked 3x3 NREL 5 MW wind farm "
        "(after Gonzalez Silva et al., ECC 2021). Evaluate controllers and agents, rank them, "
        "reproduce the paper's figures, train RL agents.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"apc-bench {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")

    def add(name: str, help_: str, epilog: str) -> argparse.ArgumentParser:
        p = sub.add_parser(
            name, help=help_, description=help_, epilog="example:\n  " + epilog,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        p.add_argument("--debug", action="store_true", help="show a traceback for an error")
        return p

    p = add("evaluate", "Run one policy on one scenario for some seeds; write the results JSON and print a table.",
            "apc-bench evaluate --policy ccl --scenario paper_12.75 --seeds 0 1 2 --out ccl.json")
    p.add_argument("--policy", required=True, metavar="NAME|PATH",
                   help=f"a baseline ({', '.join(_baseline_names())}) or a saved agent's run folder (or its model/)")
    p.add_argument("--scenario", required=True, metavar="NAME|YAML", help="a scenario name or a YAML file")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], metavar="SEED",
                   help="one episode per seed, run as one batch (default: 0)")
    p.add_argument("--out", type=Path, metavar="FILE.json",
                   help="results JSON: one object for one seed, a list of objects for several")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario field, e.g. --set episode_s=100 --set eval_start_s=50 (repeatable)")
    p.add_argument("--progress", action="store_true", help="show a progress bar over control steps")
    _add_ray_options(p)
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="with --ray and no address: the CPUs of the local cluster (default: 2)")
    p.set_defaults(handler=_cmd_evaluate, subparser=p)

    p = add("leaderboard", "Rank every policy on the same scenarios and seeds; write tables, JSONs and plots.",
            "apc-bench leaderboard --scenarios paper_12.25 paper_13 --seeds 0 1 2 --out lb/")
    p.add_argument("--scenarios", nargs="+", metavar="NAME|YAML",
                   help="scenarios (default: paper_12.25 paper_12.75 paper_13 paper_14 and every test_* scenario)")
    p.add_argument("--seeds", type=int, nargs="+", metavar="SEED", help="seeds (default: 0 1 2 3 4)")
    p.add_argument("--policies", nargs="+", metavar="NAME|PATH",
                   help=f"policies (default: every baseline, {' '.join(_baseline_names(on_request=False))}, then the "
                        "shipped agents listed in models/agents.txt; the privileged search runs only when named: "
                        "--policies search)")
    p.add_argument("--agents", nargs="+", default=[], metavar="[NAME=]PATH",
                   help="saved agents (run folders, or their model/) to add to the policies; NAME=PATH names one "
                        "(default: the run folder's name; a name must be plain: letters, digits, _, -, .)")
    p.add_argument("--workers", type=int, default=2, metavar="N", help="worker processes (default: 2; 1 runs in-process)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output folder (new or empty, unless --resume or --force)")
    p.add_argument("--resume", action="store_true",
                   help="continue the leaderboard in --out (same policies, scenarios, seeds): run only what is missing")
    p.add_argument("--force", action="store_true",
                   help="replace the leaderboard in --out (deletes its runs/, plots/, tables and manifest)")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.add_argument("--publish", type=Path, metavar="DIR",
                   help="when done, copy results.csv into DIR as the committed CSV this set is (docs/results/: "
                        "leaderboard.csv for the defaults, validation.csv, ceiling.csv, ceiling_validation.csv; "
                        "refused unless the run is one of those whole sets); then python -m apc_env.app.readme")
    _add_ray_options(p)
    p.set_defaults(handler=_cmd_leaderboard, subparser=p)

    p = add("reproduce", "Reproduce the paper's Figs. 2 to 5, its saturation pattern and RMS errors with both settings.",
            "apc-bench reproduce --out reproduce/")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], metavar="SEED",
                   help="seeds of the tables; the figures show the first (default: 0 1 2 3 4)")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.set_defaults(handler=_cmd_reproduce, subparser=p)

    p = add("train", "Train an RL agent: stable-baselines3 and sb3-contrib (the [train] extra) or RLlib (the [ray] extra).",
            "apc-bench train --algo ppo --config configs/agents/ppo.yaml --out runs/ppo --seed 1")
    p.add_argument("--algo", required=True, choices=_algo_names(), metavar="ALGO",
                   help="the algorithm: " + _algo_summaries() + " (agents/algos.py)")
    p.add_argument("--config", metavar="FILE",
                   help="hyperparameters (YAML), or the name of a shipped one in configs/agents/ "
                        "(default: the shipped config of --algo)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="run folder (model, config, logs)")
    p.add_argument("--total-steps", type=int, metavar="N", help="override the config's total environment steps")
    p.add_argument("--seed", type=int, help="override the config's training seed")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last checkpoint (exactly: as if never stopped)")
    p.set_defaults(handler=_cmd_train, subparser=p)

    p = add("sweep", "Train one run per (training seed, grid point) on Ray Tune (the [ray] extra), each into its own "
            "run folder, then rank the runs and write the IQM / CI table.",
            "apc-bench sweep --algo ppo --config configs/agents/ppo.yaml --seeds 0 1 2 --grid learning_rate=1e-4,3e-4 "
            "--out sweeps/ppo")
    p.add_argument("--algo", required=True, choices=_algo_names(), help="the algorithm (agents/algos.py)")
    p.add_argument("--config", metavar="FILE", help="the base hyperparameters (default: the shipped config of --algo)")
    p.add_argument("--seeds", type=int, nargs="+", required=True, metavar="SEED", help="training seeds")
    p.add_argument("--grid", nargs="+", default=[], metavar="KEY=V1,V2",
                   help="hyperparameters to sweep: one run per combination and seed (values read as YAML)")
    p.add_argument("--total-steps", type=int, metavar="N", help="override the config's total environment steps")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the sweep's folder (new or empty, unless --resume)")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep in --out: each run from its last checkpoint, the missing ones from scratch")
    p.add_argument("--ray", nargs="?", const="local", default="local", metavar="ADDRESS",
                   help="the cluster: a local one of --workers CPUs (default, or --ray alone), or auto, HOST:PORT, "
                        "ray://HOST:PORT")
    p.add_argument("--workers", type=int, default=2, metavar="N", help="CPUs of the local cluster (default: 2)")
    p.add_argument("--report-scenarios", nargs="+", metavar="NAME|YAML",
                   help="scenarios of the final leaderboard (default: every held-out test scenario)")
    p.add_argument("--report-seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], metavar="SEED",
                   help="episode seeds of the final leaderboard (default: 0 1 2 3 4)")
    p.add_argument("--no-report", dest="report", action="store_false", help="train only: no leaderboard, no table")
    p.set_defaults(handler=_cmd_sweep, subparser=p)

    p = add("convert-model", "Convert an SB3 model zip of apc-bench 0.1 into a model folder. It unpickles the "
            "zip's policy.pth (torch weights_only): only for files you trust.",
            "apc-bench convert-model runs/ppo/model.zip --out runs/ppo/model")
    p.add_argument("zip", type=Path, metavar="MODEL.zip", help="the SB3 zip (config.yaml and vecnormalize.npz beside it)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the model folder to write (new or empty)")
    p.add_argument("--config", type=Path, metavar="FILE", help="the run's config.yaml (default: beside the zip)")
    p.add_argument("--normalization", type=Path, metavar="FILE",
                   help="the run's vecnormalize.npz (default: beside the zip)")
    p.set_defaults(handler=_cmd_convert, subparser=p)

    p = add("bench", "Measure simulation speed and print the speed tables.",
            "apc-bench bench --quick")
    p.add_argument("--quick", action="store_true", help="a short measurement (a few seconds)")
    p.set_defaults(handler=_cmd_bench, subparser=p)

    p = add("physics", "Print the physics checks: steady curve against OpenFAST, the paper's farm, wakes against FLORIS.",
            "apc-bench physics")
    p.set_defaults(handler=_cmd_physics, subparser=p)

    p = add("suite", "Print the scenario suite: every shipped scenario's group, tier, farm, wind, conditions and "
            "feasibility margin (physics only, no policy runs).", "apc-bench suite")
    p.set_defaults(handler=_cmd_suite, subparser=p)
    return parser


def _add_ray_options(p: argparse.ArgumentParser) -> None:
    """``--ray [ADDRESS]`` and ``--seeds-per-task N`` (README, "Scale out")."""
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run on Ray (the [ray] extra): a local cluster of --workers CPUs without ADDRESS, or join "
                        "one: auto, HOST:PORT, ray://HOST:PORT")
    p.add_argument("--seeds-per-task", type=int, default=None, metavar="N",
                   help="with --ray: seeds per Ray task (default: all seeds of a (policy, scenario) pair in one)")


def _check_ray(args: argparse.Namespace) -> None:
    """``--ray`` and ``--seeds-per-task`` before any work (ray installed, a well-formed address)."""
    if args.ray is None:
        if args.seeds_per_task is not None:
            _fail("--seeds-per-task: only with --ray")
        return
    from .ray_backend import check_ray

    _checked(check_ray, args.ray, args.seeds_per_task)


def _algorithms() -> dict[str, Any]:
    """The table of agents.algos (importable without torch), or empty without the agents package."""
    try:
        from agents.algos import ALGORITHMS
    except ImportError:
        return {}
    return ALGORITHMS


def _algo_summaries() -> str:
    """``--algo``'s help: each algorithm's name and summary line."""
    rows = _algorithms().values()
    return "; ".join(f"{a.name} ({a.summary})" for a in rows) if rows else "none (install the [train] extra)"


def _algo_names() -> tuple[str, ...]:
    """``--algo`` choices, in table order."""
    return tuple(_algorithms())


# --------------------------------------------------------------------------- checks


_PATH_OPTIONS: dict[str, str] = {
    "policy": "--policy", "scenario": "--scenario", "scenarios": "--scenarios", "policies": "--policies",
    "agents": "--agents", "out": "--out", "config": "--config", "zip": "MODEL.zip", "normalization": "--normalization",
    "report_scenarios": "--report-scenarios",
}
"""The arguments that name files or folders (a name such as ``ccl`` too), by their ``argparse`` destination."""
_INPUT_FILES: tuple[str, ...] = ("config", "zip", "normalization")
"""The arguments that name one file to read."""


def _check_paths(args: argparse.Namespace) -> None:
    """Every path the user gave, before anything else: a text no file system takes (too long, a NUL) is
    one line, not an ``OSError`` later; a file to read that is there but not a regular file (a FIFO, a
    device such as ``/dev/zero``) is refused by name, not read."""
    import os
    import stat

    from ..safeio import check_path_text

    for dest, option in _PATH_OPTIONS.items():
        value = getattr(args, dest, None)
        for text in ([] if value is None else value if isinstance(value, list) else [value]):
            _checked(check_path_text, str(text), option)
            if dest not in _INPUT_FILES:
                continue
            try:
                mode = os.stat(text).st_mode
            except OSError:
                continue  # missing: the command says so in its own words
            if not stat.S_ISREG(mode) and not stat.S_ISDIR(mode):
                _fail(f"{option}: {text}: not a regular file (a FIFO, a device or a socket); refusing to read it")



def _check_policy(parser: argparse.ArgumentParser, spec: str, what: str = "--policy") -> None:
    """A policy spec, and for an agent every file of it (before any work)."""
    from .specs import check_spec

    _checked(check_spec, spec, prefix=f"{what}: ")


def _load_scenario(parser: argparse.ArgumentParser, spec: str, overrides: dict[str, Any] | None = None):
    from ..scenario import load_scenario

    return _checked(load_scenario, spec, **(overrides or {}))


def _out_file(path: Path | None) -> None:
    from .outputs import check_output_file

    if path is not None:
        _checked(check_output_file, path, prefix="--out: ")


def _out_dir(path: Path) -> None:
    from .outputs import check_output_dir

    _checked(check_output_dir, path, prefix="--out: ")


# --------------------------------------------------------------------------- commands


def _fmt_row(cells: Sequence[str], widths: Sequence[int]) -> str:
    return "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths)))


def _print_results(results: Sequence[Any]) -> None:
    """One row per seed: the primary score (if computed), then every table metric of the registry."""
    from ..metrics import METRICS, TABLE_METRICS

    keys = [k for k in ("score", *TABLE_METRICS) if k in results[0].metrics]
    header = ["seed"] + ["score" if k == "score" else METRICS[k].header for k in keys]
    rows = []
    for r in results:
        cells = [str(r.seed)]
        for k in keys:
            v = r.metrics[k]
            if v is None:
                cells.append("n/a")
            elif k == "score":
                cells.append(f"{v:.1f}")
            else:
                cells.append(format(METRICS[k].display(v), METRICS[k].fmt))
        rows.append(cells)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    print(f"{results[0].policy} on {results[0].scenario} (env {results[0].env_id}, apc-bench {results[0].version})")
    print(_fmt_row(header, widths))
    for row in rows:
        print(_fmt_row(row, widths))
    if "score" in keys:
        print("score: 100 = the paper's ccl_tcl on the same episodes; higher is better (README, 'The primary score')")


def _cmd_evaluate(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from ..safeio import excerpt
    from ..scenario import OVERRIDE_KEYS
    from .specs import cannot_act, evaluate

    overrides = dict(_parse_override(text) for text in args.overrides)
    unknown = [k for k in overrides if k not in OVERRIDE_KEYS]
    if unknown:
        _fail(f"--set: unknown scenario field {excerpt(repr(unknown[0]), 60)} (allowed: {', '.join(OVERRIDE_KEYS)})")
    seeds = _seed_list(args.seeds)
    _check_policy(parser, args.policy)
    scenario = _load_scenario(parser, args.scenario, overrides)
    why = cannot_act(args.policy, scenario)
    if why is not None:
        _fail(f"--policy {args.policy}: {why}: give a scenario of the farm size it was trained on, "
              "or use a parameter-shared (ppo-ma) agent")
    from ..evaluation import check_evaluation_memory

    _checked(check_evaluation_memory, scenario, len(seeds), prefix="--scenario: " if not overrides else "--set: ")
    _out_file(args.out)
    if args.workers < 1:
        _fail(f"--workers: must be >= 1, got {args.workers}")
    _check_ray(args)
    if args.ray is None:
        results = evaluate(args.policy, scenario, seeds, progress=args.progress)
    else:
        from .ray_backend import evaluate_on_ray

        results = evaluate_on_ray(args.policy, scenario, seeds, address=args.ray, num_cpus=args.workers,
                                  seeds_per_task=args.seeds_per_task)
    _print_results(results)
    if args.out is not None:
        from ..safeio import write_atomic

        payload = results[0].to_json() if len(results) == 1 else [r.to_json() for r in results]
        write_atomic(args.out, json.dumps(payload, indent=2) + "\n")
        print(f"wrote {args.out}")
    return 0


def _cmd_leaderboard(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from .leaderboard import (
        DEFAULT_SEEDS, LeaderboardInterrupted, agents_left_out, check_leaderboard, default_policies, default_scenarios,
        run_leaderboard,
    )

    if args.workers < 1:
        _fail(f"--workers: must be >= 1, got {args.workers}")
    _check_ray(args)
    policies = list(args.policies) if args.policies else default_policies()
    if not args.policies and agents_left_out():
        print("note: the shipped agents are left out: torch is not installed in this Python (the training "
              "extra: pip install torch==2.13.0 && pip install -e '.[train]')", file=sys.stderr)
    policies += [a for a in args.agents if a not in policies]
    for p in policies:
        _check_policy(parser, p, "--agents" if p in args.agents else "--policies")
    scenarios = args.scenarios or default_scenarios()
    for s in scenarios:
        _load_scenario(parser, s)
    seeds = _seed_list(args.seeds) if args.seeds is not None else None
    _checked(check_leaderboard, scenarios, seeds if seeds is not None else DEFAULT_SEEDS, policies, args.out,
             args.workers, resume=args.resume, force=args.force, ray=args.ray, seeds_per_task=args.seeds_per_task)
    chosen = None
    if args.publish is not None:
        from .publish import published_set

        from .outputs import check_output_dir

        chosen = _checked(published_set, policies, scenarios, seeds if seeds is not None else DEFAULT_SEEDS)
        _checked(check_output_dir, args.publish, prefix="--publish: ")
    _out_dir(args.out)
    try:
        run_leaderboard(scenarios, seeds, policies, args.out, workers=args.workers, progress=args.progress,
                        resume=args.resume, force=args.force, ray=args.ray, seeds_per_task=args.seeds_per_task)
    except LeaderboardInterrupted as stop:
        _ignore_further_interrupts()
        again = [a for a in args.argv if a != "--force"] + ([] if args.resume else ["--resume"])
        print(f"\napc-bench leaderboard: interrupted: {stop.finished} of {stop.total} (policy, scenario) pairs are "
              f"done, their results in {stop.out_dir / 'runs'}; continue with: "
              f"{shlex.join(['apc-bench', *again])}", file=sys.stderr)
        return 130
    print(f"see {args.out / 'leaderboard.md'}")
    if chosen is not None:
        from .publish import publish

        written = _checked(publish, args.out / "results.csv", args.publish, chosen)
        print(f"published {written}; regenerate the pages' tables from it: python -m apc_env.app.readme")
    return 0


def _cmd_reproduce(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from .reproduce import run_reproduce

    seeds = _seed_list(args.seeds)
    _out_dir(args.out)
    result = run_reproduce(args.out, seeds=seeds, progress=args.progress)
    print("files:", ", ".join(str(Path(f).name) for f in result["files"]))
    return 0


def _cmd_train(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    hint = "If torch or stable-baselines3 is what is missing, install the RL extras: pip install -e '.[train]'."
    try:
        from agents.config import resolve_config_path
    except ImportError as err:
        print(f"apc-bench train: cannot import the training code (agents.config: {err}).\n{hint}", file=sys.stderr)
        return 1
    config = _checked(resolve_config_path, args.config if args.config is not None else args.algo, prefix="--config: ")
    try:
        training = importlib.import_module("agents.train")
    except ImportError as err:
        print(f"apc-bench train: cannot import the training code (agents.train: {err}).\n{hint}", file=sys.stderr)
        return 1
    check = getattr(training, "check_run", None)
    if check is not None:  # a bad config or run folder is a usage error, found before any training starts
        _checked(check, args.algo, config, args.out, args.total_steps, args.seed, args.resume)
    _out_dir(args.out)
    train_args = argparse.Namespace(
        algo=args.algo, config=config, out=args.out, total_steps=args.total_steps, seed=args.seed, resume=args.resume,
    )
    result = training.cli_train(train_args)
    return result if isinstance(result, int) and not isinstance(result, bool) else 0


def _cmd_sweep(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from .ray_backend import check_ray
    from .sweep import SweepInterrupted, check_sweep, run_sweep

    if args.workers < 1:
        _fail(f"--workers: must be >= 1, got {args.workers}")
    _checked(check_ray, args.ray)
    config = args.config if args.config is not None else args.algo
    _checked(check_sweep, args.algo, config, args.seeds, args.grid, args.out, args.total_steps, args.resume)
    report_seeds = _seed_list(args.report_seeds)
    for s in args.report_scenarios or []:
        _load_scenario(parser, s)
    _out_dir(args.out)
    try:
        result = run_sweep(args.algo, config, args.seeds, args.grid, args.out, address=args.ray, workers=args.workers,
                           total_steps=args.total_steps, resume=args.resume, report_scenarios=args.report_scenarios,
                           report_seeds=report_seeds, report=args.report)
    except SweepInterrupted as stop:
        _ignore_further_interrupts()
        again = args.argv + ([] if args.resume else ["--resume"])
        print(f"\napc-bench sweep: interrupted: {stop.finished} of {stop.total} runs finished; the others continue "
              f"from their last checkpoint with: {shlex.join(['apc-bench', *again])}", file=sys.stderr)
        return 130
    for t in result["trials"]:
        score = "n/a" if t["score"] is None else f"{t['score']:.1f}"
        state = "finished" if t["finished"] else "stopped"
        print(f"{t['label']} seed {t['seed']}: {state}{', resumed' if t['resumed'] else ''}, "
              f"validation score {score}: {t['run_dir']}")
    if result["report"] is not None:
        print(f"see {result['report']}")
    return 0


def _cmd_convert(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from agents.convert import WARNING, convert

    if not args.zip.is_file():
        _fail(f"{args.zip}: no such file")
    print(f"apc-bench convert-model: {WARNING}", file=sys.stderr)
    _out_dir(args.out.parent)
    path = _checked(convert, args.zip, args.out, args.config, args.normalization)
    print(f"wrote {path} (a model folder: tensors and a strict config, nothing pickled)")
    return 0


def _cmd_bench(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    try:
        from .bench import run_bench
    except ImportError as err:
        print(f"apc-bench bench: the benchmark module is not available (apc_env.app.bench: {err})", file=sys.stderr)
        return 1
    run_bench(quick=args.quick)
    return 0


def _cmd_physics(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from .physics_report import run_physics_report

    run_physics_report()
    return 0


def _cmd_suite(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from .suite import run_suite_report

    run_suite_report()
    return 0


def _ignore_further_interrupts() -> None:
    """After a Ctrl-C has been handled, a second one must not cut the orderly exit short."""
    import signal

    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread
        pass


def _one_line(err: BaseException) -> str:
    """An error's message on one line (a library's message may span several)."""
    return " ".join(str(err).split())


def _user_error(err: BaseException) -> bool:
    """A UsageError, a model or checkpoint file refused while working (agents.safefiles.ModelFileError), a
    result that cannot be written (apc_env.safeio.OutputWriteError), or no Ray cluster at ``--ray ADDRESS``
    (apc_env.app.ray_backend.RayConnectionError)."""
    from ..safeio import OutputWriteError

    if isinstance(err, (UsageError, OutputWriteError)):
        return True
    ray_backend = sys.modules.get("apc_env.app.ray_backend")
    if ray_backend is not None and isinstance(err, ray_backend.RayConnectionError):
        return True
    safefiles = sys.modules.get("agents.safefiles")
    return safefiles is not None and isinstance(err, safefiles.ModelFileError)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``apc-bench`` console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    args.argv = argv
    try:
        _check_paths(args)
        return args.handler(args, args.subparser)
    except KeyboardInterrupt:
        if args.debug:
            raise
        _ignore_further_interrupts()
        print(f"\n{args.subparser.prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        if args.debug or not _user_error(err):
            raise
        print(f"{args.subparser.prog}: error: {_one_line(err)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
