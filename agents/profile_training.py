"""Where PPO training time goes: the simulator, the env adapters, SB3's rollout and update.

``python -m agents.profile_training [--config FILE] [--steps 200000]`` trains the config's
PPO (single agent) for ``steps`` timesteps in a temporary directory under cProfile and
prints env steps per second and the share of wall time inside: the farm physics
(``FarmModel.step``), the whole vector-env step (physics + episode bookkeeping + SB3
bridge, as ``StepTimer`` measures in every run's timing.json), the policy forward passes
during rollouts, and PPO's gradient updates. Evaluation and checkpoints are switched off.
:func:`env_share` is the same run without the profiler, as ``apc-bench bench`` reports it.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import json
import pstats
import tempfile
import time
from pathlib import Path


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
    parser.add_argument("--config", default="ppo")
    parser.add_argument("--steps", type=int, default=200_000)
    ns = parser.parse_args()
    for key, value in profile(ns.config, ns.steps).items():
        print(f"{key:24s} {value:10.3f}")


if __name__ == "__main__":
    main()
