"""Entry point of training: ``apc-bench train`` calls :func:`check_run`, then :func:`cli_train`.

``train(algo, config_path, out_dir, total_steps=None, seed=None, resume=False)`` loads the
config strictly (:mod:`agents.config`), applies the overrides, and runs the algorithm's
script from the table :mod:`agents.algos`. Each script is also a module entry point:
``python -m agents.ppo --config FILE --out DIR [--total-steps N] [--seed S] [--resume]``.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from .algos import algorithm, args_class, script
from .config import ENV_ID, load_config, resolve_config_path


def resolve_args(algo: str, config_path: str | Path, total_steps: int | None = None, seed: int | None = None):
    """The script's ``Args`` from a config file with the command-line overrides applied."""
    algorithm(algo)
    _, args = load_config(resolve_config_path(config_path), args_class(algo), algo=algo)
    changes: dict[str, Any] = {}
    if total_steps is not None:
        changes["total_timesteps"] = int(total_steps)
    if seed is not None:
        changes["seed"] = int(seed)
    if changes:
        args = dataclasses.replace(args, **changes)
        args.validate()
    args.check_scenarios()  # the checks that read scenario files: for training only (a loaded model reads none)
    return args


def check_run(algo: str, config_path: str | Path, out_dir: str | Path, total_steps: int | None = None,
              seed: int | None = None, resume: bool = False):
    """Every check of a training command, before any work: the config, the overrides, the run folder
    and, when resuming, its latest checkpoint (:func:`agents.runner.check_run_dir`). ValueError
    (one line) for a bad one; returns the resolved ``Args``."""
    from .runner import check_run_dir

    args = resolve_args(algo, config_path, total_steps, seed)
    check = getattr(script(algo), "check_train", None)
    if check is not None:  # the script's own refusals (agents.algos), e.g. a missing extra
        check(args, resume)
    check_run_dir(algo, args, out_dir, resume)
    return args


def train(
    algo: str,
    config_path: str | Path,
    out_dir: str | Path,
    total_steps: int | None = None,
    seed: int | None = None,
    resume: bool = False,
    *,
    progress: bool = True,
    callbacks: list | None = None,
) -> Path:
    """Train ``algo`` (a name of :mod:`agents.algos`) with a config into ``out_dir``; the final model folder.

    ``total_steps`` and ``seed`` override the config's ``total_timesteps`` and ``seed``;
    ``resume`` continues from the latest checkpoint in ``out_dir`` (the config must then
    equal the run's, except total_timesteps). ``callbacks``: extra SB3 callbacks.
    """
    args = resolve_args(algo, config_path, total_steps, seed)
    return script(algo).main(args, out_dir, resume=resume, progress=progress, callbacks=callbacks)


def cli_train(args: argparse.Namespace) -> Path:
    """``apc-bench train``: a Namespace with algo, config, out, total_steps, seed, resume."""
    path = train(args.algo, args.config, args.out, total_steps=args.total_steps, seed=args.seed, resume=args.resume)
    if path.exists():
        print(f"model: {path}")
    return path


def script_main(algo: str) -> None:
    """``python -m agents.<script>``: the same options as ``apc-bench train``."""
    module = algorithm(algo).script
    parser = argparse.ArgumentParser(prog=f"python -m {module}", description=f"Train {algo} on {ENV_ID}.")
    parser.add_argument("--config", default=algo, help="config YAML (default: the shipped configs/agents one)")
    parser.add_argument("--out", required=True, help="run directory")
    parser.add_argument("--total-steps", type=int, default=None, dest="total_steps")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--resume", action="store_true")
    ns = parser.parse_args()
    ns.algo = algo
    try:
        check_run(algo, ns.config, ns.out, ns.total_steps, ns.seed, ns.resume)
    except ValueError as err:
        parser.error(str(err))
    cli_train(ns)
