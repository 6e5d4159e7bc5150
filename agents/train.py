"""Entry point of training: ``apc-bench train`` calls :func:`cli_train`.

``train(algo, config_path, out_dir, total_steps=None, seed=None, resume=False)`` loads the
config strictly (:mod:`agents.config`), applies the overrides, and runs the algorithm's
script (:mod:`agents.ppo`, :mod:`agents.sac`, :mod:`agents.ppo_ma`). Each script is also a
module entry point: ``python -m agents.ppo --config FILE --out DIR [--total-steps N]
[--seed S] [--resume]``.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from .config import ALGOS, load_config, resolve_config_path

_MODULES = {"ppo": "agents.ppo", "sac": "agents.sac", "ppo-ma": "agents.ppo_ma"}


def resolve_args(algo: str, config_path: str | Path, total_steps: int | None = None, seed: int | None = None):
    """The script's ``Args`` from a config file with the command-line overrides applied."""
    from .loading import args_class

    if algo not in ALGOS:
        raise ValueError(f"algo: expected one of {', '.join(ALGOS)}, got {algo!r}")
    _, args = load_config(resolve_config_path(config_path), args_class(algo), algo=algo)
    changes: dict[str, Any] = {}
    if total_steps is not None:
        changes["total_timesteps"] = int(total_steps)
    if seed is not None:
        changes["seed"] = int(seed)
    if changes:
        args = dataclasses.replace(args, **changes)
        args.validate()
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
    """Train ``algo`` ("ppo", "sac" or "ppo-ma") with a config into ``out_dir``; the final model's path.

    ``total_steps`` and ``seed`` override the config's ``total_timesteps`` and ``seed``;
    ``resume`` continues from the latest checkpoint in ``out_dir`` (the config must then
    equal the run's, except total_timesteps). ``callbacks``: extra SB3 callbacks.
    """
    import importlib

    args = resolve_args(algo, config_path, total_steps, seed)
    module = importlib.import_module(_MODULES[algo])
    return module.main(args, out_dir, resume=resume, progress=progress, callbacks=callbacks)


def cli_train(args: argparse.Namespace) -> Path:
    """``apc-bench train``: a Namespace with algo, config, out, total_steps, seed, resume."""
    path = train(args.algo, args.config, args.out, total_steps=args.total_steps, seed=args.seed, resume=args.resume)
    if path.exists():
        print(f"model: {path}")
    return path


def script_main(algo: str) -> None:
    """``python -m agents.<script>``: the same options as ``apc-bench train``."""
    parser = argparse.ArgumentParser(prog=f"python -m {_MODULES[algo]}", description=f"Train {algo} on apc_env/WakedFarm-v0.")
    parser.add_argument("--config", default=algo, help="config YAML (default: the shipped configs/agents one)")
    parser.add_argument("--out", required=True, help="run directory")
    parser.add_argument("--total-steps", type=int, default=None, dest="total_steps")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--resume", action="store_true")
    ns = parser.parse_args()
    ns.algo = algo
    cli_train(ns)
