"""Where PPO training time goes: the simulator, the env adapters, SB3's rollout and update.

``python -m agents.profile_training [--config FILE] [--steps 200000]`` trains the config's
PPO (single agent) for ``steps`` timesteps in a temporary directory under cProfile and
prints env steps per second and the share of wall time inside: the farm physics
(``FarmModel.step``), the whole vector-env step (physics + episode bookkeeping + SB3
bridge, as ``StepTimer`` measures in every run's timing.json), the policy forward passes
during rollouts, and PPO's gradient updates. Evaluation and checkpoints are switched off.
:func:`env_share` is the same run without the profiler, as ``apc-bench bench`` reports it;
``--split`` (:func:`env_split`) adds, still without the profiler, the part of the env's time
spent inside its compiled kernels (numba's call overhead included): what the env would cost
with no Python around them.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import dataclasses
import json
import pstats
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

_KERNELS = {
    "apc_env.core.kernels": ("_control_serial", "_control_parallel", "_wake_serial", "_wake_parallel"),
    "apc_env.envs.fused": ("actions_to_demand", "after_step", "after_step_parallel", "after_step_observe",
                           "after_step_observe_parallel", "observation", "observation_parallel", "scada_sample"),
}
"""The compiled entry points an env step calls, by module (each looked up there at call time)."""
_WARM_STEPS = 25
"""Steps of the warm-up before a timed run: past two wake ticks, so every kernel a step calls is loaded."""


def _cumtime(stats: pstats.Stats, file_part: str, func: str) -> float:
    total = 0.0
    for (filename, _, name), (_, _, _, ct, _) in stats.stats.items():
        if name == func and file_part in filename:
            total += ct
    return total


def _short_run_args(config: str, steps: int):
    """The config's PPO args for ``steps`` timesteps with no periodic evaluation or checkpoint and
    the final evaluation cut to one scenario and seed (evaluations are outside the timed share)."""
    from .train import resolve_args

    args = resolve_args("ppo", config, total_steps=steps)
    return dataclasses.replace(args, eval_every=10**12, checkpoint_every=10**12,
                               eval_scenarios=args.eval_scenarios[:1], eval_seeds=args.eval_seeds[:1])


def env_share(config: str = "ppo", steps: int = 65_536) -> float:
    """The share of training wall time inside the env's reset and step (``timing.json``'s
    ``sim_share``) of the config's PPO trained for ``steps`` timesteps, no profiler: what
    ``apc-bench bench`` reports. Evaluation and checkpoint time are outside the training time."""
    from . import ppo

    with tempfile.TemporaryDirectory() as tmp:
        ppo.main(_short_run_args(config, steps), Path(tmp) / "run", progress=False)
        return float(json.loads((Path(tmp) / "run" / "timing.json").read_text())["sim_share"])


@contextlib.contextmanager
def _kernel_clock() -> Iterator[dict[str, float]]:
    """Time spent in :data:`_KERNELS` while inside the training env's reset and step (``StepTimer``),
    in ``clock["kernels_s"]``; everything is put back on exit. Costs two clock reads a kernel call."""
    import importlib

    from .wrappers import StepTimer

    clock = {"kernels_s": 0.0, "inside": 0.0}
    saved: list[tuple[object, str, object]] = []

    def timed(fn):
        def call(*args):
            t0 = time.perf_counter()
            out = fn(*args)
            if clock["inside"]:
                clock["kernels_s"] += time.perf_counter() - t0
            return out
        return call

    def inside(fn):
        def call(*args):
            clock["inside"] = 1.0
            try:
                return fn(*args)
            finally:
                clock["inside"] = 0.0
        return call

    targets = [(importlib.import_module(m), name, timed) for m, names in _KERNELS.items() for name in names]
    targets += [(StepTimer, name, inside) for name in ("reset", "step_wait")]
    try:
        for owner, name, wrap in targets:
            original = owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name)
            saved.append((owner, name, original))
            setattr(owner, name, wrap(original))
        yield clock
    finally:
        for owner, name, original in reversed(saved):
            setattr(owner, name, original)


def env_split(config: str = "ppo", steps: int = 65_536) -> dict[str, float]:
    """:func:`env_share` (``"env"``), the share of training wall time inside the env's compiled
    kernels (``"kernels"``) and the farm steps per second of training (``"env_steps_per_s"``,
    ``timing.json``'s), from one training run without the profiler.

    The training env is built and stepped once before, so that numba's one-time start-up and
    the kernels' loads from its disk cache (about a second in a fresh process) fall outside
    both shares, as in a long training run.
    """
    from . import ppo
    from .common import make_env

    args = _short_run_args(config, steps)
    warm, _ = make_env(args)
    warm.reset()
    for _ in range(_WARM_STEPS):
        warm.step(np.zeros((warm.num_envs, *warm.action_space.shape), np.float32))
    warm.close()
    with tempfile.TemporaryDirectory() as tmp, _kernel_clock() as clock:
        ppo.main(args, Path(tmp) / "run", progress=False)
        timing = json.loads((Path(tmp) / "run" / "timing.json").read_text())
    train_wall = timing["sim_seconds"] / max(timing["sim_share"], 1e-12)
    return {"env": float(timing["sim_share"]), "kernels": clock["kernels_s"] / train_wall,
            "env_steps_per_s": float(timing["env_steps_per_s"])}


def profile(config: str = "ppo", steps: int = 200_000) -> dict[str, float]:
    from . import ppo

    args = _short_run_args(config, steps)
    with tempfile.TemporaryDirectory() as tmp:
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        ppo.main(args, Path(tmp) / "run", progress=False)
        prof.disable()
        wall = time.perf_counter() - t0
        timing = (Path(tmp) / "run" / "timing.json").read_text()
    stats = pstats.Stats(prof)
    learn = _cumtime(stats, "on_policy_algorithm", "learn")
    out = {
        "wall_s": wall,
        "learn_s": learn,
        "env_steps_per_s": steps / learn,
        "physics_share": _cumtime(stats, "apc_env/core/farm", "step") / learn,
        "vector_env_step_share": _cumtime(stats, "agents/sb3_bridge", "step_wait") / learn,
        "rollout_share": _cumtime(stats, "on_policy_algorithm", "collect_rollouts") / learn,
        "update_share": _cumtime(stats, "ppo/ppo", "train") / learn,
    }
    print(f"timing.json of the run (no profiler overhead in its rates):\n{timing}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m agents.profile_training", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="ppo", help="a PPO config: a shipped name or a YAML file (default: ppo)")
    parser.add_argument("--steps", type=int, default=200_000, help="timesteps to train (default: 200,000)")
    parser.add_argument("--split", action="store_true",
                        help="no profiler: the env's share and its compiled kernels' share of training time")
    ns = parser.parse_args()
    result = env_split(ns.config, ns.steps) if ns.split else profile(ns.config, ns.steps)
    for key, value in result.items():
        print(f"{key:24s} {value:10.3f}")


if __name__ == "__main__":
    main()
