"""Speed figures: ``apc-bench bench``.

Medians of several repeats, measured side by side in one run with Gymnasium's CartPole-v1
as the yardstick (this machine is shared and noisy: compare ratios, not absolutes).
Targets are those of the issues; the table says where each stands.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from .core import FarmConditions, FarmModel, SimParams, grid_layout


def _median_rate(fn: Callable[[], int], repeats: int) -> float:
    """Median over ``repeats`` of (work units done by fn) / (seconds it took)."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = fn()
        rates.append(n / (time.perf_counter() - t0))
    return float(np.median(rates))


def cartpole_steps_per_s(steps: int, repeats: int) -> float:
    """Raw CartPole-v1 steps per second (unwrapped env, actions drawn beforehand)."""
    import gymnasium as gym

    env = gym.make("CartPole-v1").unwrapped
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 2, steps)

    def run() -> int:
        for a in actions:
            _, _, term, _, _ = env.step(int(a))
            if term:
                env.reset()
        return steps

    return _median_rate(run, repeats)


def paper_farm(batch: int, sim: SimParams | None = None) -> tuple[FarmModel, FarmConditions]:
    xy = np.broadcast_to(grid_layout(3, 3, 5.0), (batch, 9, 2))
    cond = FarmConditions(xy, np.full(batch, 12.75), np.full(batch, 270.0), np.full(batch, 0.08), np.zeros(batch))
    return FarmModel(sim), cond


def core_steps_per_s(batch: int, steps: int, repeats: int, sim: SimParams | None = None) -> float:
    """Farm control steps per second of the core (farms x steps / s), all substeps included."""
    model, cond = paper_farm(batch, sim)
    rngs = [np.random.default_rng(b) for b in range(batch)]
    state = model.reset(cond, np.full((batch, 9), 2.5e6), rngs, duration_s=1000.0)
    demands = np.random.default_rng(1).uniform(1.5e6, 3.5e6, (16, batch, 9))

    def run() -> int:
        for k in range(steps):
            model.step(state, demands[k % 16])
        return steps * batch

    return _median_rate(run, repeats)


def core_reset_ms(repeats: int) -> float:
    """Median time (ms) of a reset of one 3 x 3 farm to its steady state."""
    model, cond = paper_farm(1)
    times = []
    for r in range(max(repeats, 5)):
        t0 = time.perf_counter()
        model.reset(cond, np.full((1, 9), 2.5e6), [np.random.default_rng(r)], duration_s=1000.0)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def run_bench(quick: bool = False, repeats: int = 5) -> list[dict[str, object]]:
    """Measure and print the benchmark table; return its rows."""
    reps = 2 if quick else repeats
    n1, nb, ncp = (300, 20, 2000) if quick else (5000, 200, 50_000)
    rows: list[dict[str, object]] = []

    def add(what: str, value: float, unit: str, target: str = "") -> None:
        rows.append({"what": what, "value": value, "unit": unit, "target": target})
        print(f"| {what} | {value:,.1f} {unit} | {target} |", flush=True)

    print("| measure | median | target |\n|---|---|---|")
    cp = cartpole_steps_per_s(ncp, reps)
    add("CartPole-v1 raw steps/s (yardstick)", cp, "steps/s")
    b1 = core_steps_per_s(1, n1, reps)
    add("core, B = 1, 3x3 farm", b1, "farm steps/s", ">= 10,000")
    bb = core_steps_per_s(1024, nb, reps)
    add("core, B = 1024, 3x3 farm", bb, "farm steps/s", ">= 1,000,000")
    add("core, B = 1, 2 physics substeps", core_steps_per_s(1, n1, reps, SimParams(n_substeps=2)), "farm steps/s")
    add("core reset to steady state, 3x3", core_reset_ms(reps), "ms", "< 50 ms")
    add("core B = 1 / CartPole", b1 / cp, "x")
    try:
        from .envs.bench import run_env_bench
    except ImportError:
        run_env_bench = None
    if run_env_bench is not None:
        for r in run_env_bench(repeats=reps, quick=quick):
            add(str(r["what"]), float(r["value"]), str(r["unit"]), str(r.get("target", "")))
    return rows


if __name__ == "__main__":
    run_bench()
