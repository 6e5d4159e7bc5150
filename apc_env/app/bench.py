"""Speed and memory figures: ``apc-bench bench``.

Medians of several repeats, measured side by side in one run with Gymnasium's CartPole-v1
(raw, and its native vector env) as the yardstick: this machine is shared and noisy, so
compare ratios, not absolutes. Random actions and demands are drawn before the timed loops,
so only stepping is timed. Targets are those of the issues; the table says where each stands.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Callable

import numba
import numpy as np

from ..core import FarmConditions, FarmModel, SimParams, grid_layout
from ..registration import ENV_ID


def _median(fn: Callable[[], float], repeats: int) -> float:
    return float(statistics.median(fn() for _ in range(max(1, repeats))))


def _rate(loop: Callable[[], int]) -> float:
    t0 = time.perf_counter()
    n = loop()
    return n / (time.perf_counter() - t0)


def _reset_with_actions(env: Any, steps: int, warm: bool = True) -> np.ndarray:
    """Reset ``env`` (seed 0) and draw ``steps`` random actions (seed 0); with ``warm``, one step taken first
    (the first step loads the compiled kernels, and a Gymnasium env's checker runs)."""
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, *env.action_space.shape)).astype(np.float32)
    if warm:
        env.step(actions[0])
    return actions


def cartpole(steps: int) -> float:
    """Raw CartPole-v1 steps/s: the unwrapped env, as Gymnasium's own speed floor."""
    import gymnasium as gym

    env = gym.make("CartPole-v1").unwrapped
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 2, steps)

    def loop() -> int:
        for a in actions:
            _, _, term, _, _ = env.step(int(a))
            if term:
                env.reset()
        return steps

    return _rate(loop)


def cartpole_vector(num_envs: int, steps: int) -> float:
    """CartPole-v1's native vector env (``vector_entry_point``): env steps/s over all sub-envs."""
    import gymnasium as gym

    env = gym.make_vec("CartPole-v1", num_envs=num_envs, vectorization_mode="vector_entry_point")
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 2, (steps, num_envs))
    return _rate(lambda: num_envs * sum(1 for a in actions if env.step(a)))


def farm_conditions(batch: int, rows: int = 3, cols: int = 3, spacing_d: float = 5.0, speed: float = 12.75,
                    **events: Any) -> FarmConditions:
    """B copies of a rows x cols farm from 270 deg (default: the paper's 3 x 3 at 5 D, 12.75 m/s)."""
    n = rows * cols
    xy = np.broadcast_to(grid_layout(rows, cols, spacing_d), (batch, n, 2))
    return FarmConditions(xy, np.full(batch, speed), np.full(batch, 270.0), np.full(batch, 0.08), np.zeros(batch), **events)


def paper_farm(batch: int, sim: SimParams | None = None) -> tuple[FarmModel, FarmConditions]:
    """The paper's 3 x 3 farm at 5 D, 12.75 m/s from 270 deg, B copies."""
    return FarmModel(sim), farm_conditions(batch)


def core(batch: int, steps: int, sim: SimParams | None = None, cond: FarmConditions | None = None,
         episode_s: float = 1000.0) -> float:
    """Farm control steps/s of the core (farms x steps / s), all substeps and wake ticks included."""
    model = FarmModel(sim)
    cond = cond if cond is not None else farm_conditions(batch)
    n = cond.n_turbines
    state = model.reset(cond, np.full((batch, n), 2.5e6), [np.random.default_rng(b) for b in range(batch)], episode_s)
    demands = np.random.default_rng(1).uniform(1.5e6, 3.5e6, (16, batch, n))
    for k in range(10):  # the first wake tick: loads the kernels outside the timing
        model.step(state, demands[k])

    def loop() -> int:
        for k in range(steps):
            model.step(state, demands[k % 16])
        return steps * batch

    return _rate(loop)


def core_state_kb_per_farm(batch: int) -> float:
    """kB (1000 bytes) of core state per farm of the paper's 3 x 3 farm, 1000 s, after reset and steps."""
    model, cond = paper_farm(batch)
    state = model.reset(cond, np.full((batch, 9), 2.5e6), [np.random.default_rng(b) for b in range(batch)], 1000.0)
    for _ in range(12):
        model.step(state, np.full((batch, 9), 2.5e6))
    return state.nbytes() / batch / 1e3


def core_reset_ms(repeats: int) -> float:
    model, cond = paper_farm(1)
    times = []
    for r in range(max(repeats, 5)):
        t0 = time.perf_counter()
        model.reset(cond, np.full((1, 9), 2.5e6), [np.random.default_rng(r)])
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


_FIRST_STEP = (
    "import time; t0 = time.perf_counter()\n"
    "import numpy as np\n"
    "from apc_env.app.bench import paper_farm\n"
    "model, cond = paper_farm(1)\n"
    "state = model.reset(cond, np.full((1, 9), 2.5e6), [np.random.default_rng(0)])\n"
    "for _ in range(10): model.step(state, np.full((1, 9), 2.5e6))\n"
    "print(time.perf_counter() - t0)\n"
)


def first_step_s(cold: bool) -> float:
    """Seconds from a fresh interpreter to the first wake tick: with an empty numba cache
    (``cold``: compiles every kernel) or with the cache on disk (loads them)."""
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        if cold:
            env["NUMBA_CACHE_DIR"] = tmp
        out = subprocess.run([sys.executable, "-c", _FIRST_STEP], env=env, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def single_env(steps: int) -> float:
    import gymnasium as gym

    import apc_env  # noqa: F401  (registers the id)

    env = gym.make(ENV_ID, scenario="paper_13")
    actions = _reset_with_actions(env, steps)
    return _rate(lambda: sum(1 for a in actions if env.step(a)))


def _paper_vector_env(num_envs: int, num_threads: int | str | None = None) -> Any:
    """The bench's vector env: ``num_envs`` farms of ``paper_13``, every info key built; ``num_threads`` None:
    the default (``SimParams.num_threads``)."""
    from ..envs import WakedFarmVectorEnv

    return WakedFarmVectorEnv(num_envs, scenario="paper_13", **({} if num_threads is None else {"num_threads": num_threads}))


def vector_env(num_envs: int, steps: int, num_threads: int | str | None = None) -> float:
    """Farm steps/s of the vector env on ``paper_13`` with random actions, every info key built;
    ``num_threads`` None: the default (``SimParams.num_threads``)."""
    env = _paper_vector_env(num_envs, num_threads)
    actions = _reset_with_actions(env, steps)
    return _rate(lambda: num_envs * sum(1 for a in actions if env.step(a)))


def vector_env_pair(num_envs: int, steps: int, chunk: int = 10) -> float:
    """The default vector env's farm steps/s over the serial one's, the two stepped in turn ``chunk`` steps at
    a time in this process (``steps`` each): both see the same minute and the same cores. Beside busy cores
    the scheduler's placement of a process moves separate figures a lot (paired ratios of separate runs,
    both serial, 0.53-1.46 in one minute); in turn, each chunk's two halves share it."""
    envs = [_paper_vector_env(num_envs), _paper_vector_env(num_envs, num_threads=1)]
    actions = [_reset_with_actions(env, steps) for env in envs]
    spent = [0.0, 0.0]
    for start in range(0, steps, chunk):
        for i, env in enumerate(envs):
            t0 = time.perf_counter()
            for a in actions[i][start:start + chunk]:
                env.step(a)
            spent[i] += time.perf_counter() - t0
    return spent[1] / spent[0]


def auto_threaded_share(num_envs: int, steps: int) -> float:
    """The share of the compiled kernel calls that ``num_threads="auto"`` ran threaded over ``steps`` steps of
    a new vector env (as :func:`vector_env` steps it): on a busy machine it must be 0."""
    env = _paper_vector_env(num_envs, num_threads="auto")
    calls = env.model.thread_chooser.calls  # the model's (envs of equal SimParams share one): counted from here
    before = dict(calls)
    for a in _reset_with_actions(env, steps, warm=False):
        env.step(a)
    threaded, serial = calls["threaded"] - before["threaded"], calls["serial"] - before["serial"]
    return threaded / max(1, threaded + serial)


def parallel(steps: int) -> float:
    from ..envs.parallel_env import parallel_env

    env = parallel_env(scenario="paper_13")
    env.reset(seed=0)
    acts = np.random.default_rng(0).uniform(-1, 1, (steps, len(env.possible_agents), 1)).astype(np.float32)
    actions = [dict(zip(env.possible_agents, row)) for row in acts]
    env.step(actions[0])  # warm: the first step loads the compiled kernels
    return _rate(lambda: sum(1 for a in actions if env.step(a)))


def env_reset_ms(scenario: str, n: int) -> float:
    import gymnasium as gym

    import apc_env  # noqa: F401

    env = gym.make(ENV_ID, scenario=scenario)
    env.reset(seed=0)
    times = []
    for i in range(n):
        t0 = time.perf_counter()
        env.reset(seed=i + 1)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def _events(batch: int) -> dict[str, np.ndarray]:
    """A direction turn of 20 deg over 60 s from 100 s, and turbine 4 out from 50 s, in every farm."""
    trips = np.full((batch, 9), np.inf)
    trips[:, 4] = 50.0
    return {"direction_times_s": np.tile([0.0, 100.0, 160.0], (batch, 1)),
            "direction_deg": np.tile([270.0, 270.0, 290.0], (batch, 1)), "trip_time_s": trips}


def render_fps(frames: int) -> float:
    """``rgb_array`` frames/s of the single env at its default size, one step and one frame at a
    time (as ``RecordVideo`` records), from 60 s into ``paper_12.25``."""
    import gymnasium as gym

    import apc_env  # noqa: F401

    env = gym.make(ENV_ID, scenario="paper_12.25", render_mode="rgb_array")
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    for _ in range(600):
        env.step(action)
    env.render()

    def loop() -> int:
        for _ in range(frames):
            env.step(action)
            env.render()
        return frames

    return _rate(loop)


def _spin(started: Any) -> None:  # pragma: no cover - runs in a child process
    """A CPU-bound process: what a training job or a second experiment is to the bench."""
    started.set()
    while True:
        pass


def cores() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


@contextmanager
def busy_machine(processes: int | None = None) -> Iterator[int]:
    """One CPU-bound process per core (or ``processes``) beside the body, stopped on the way out
    (exceptions and Ctrl-C included): the bench's "busy machine" rows run inside."""
    ctx = mp.get_context("spawn")
    events = [ctx.Event() for _ in range(processes or cores())]
    procs = [ctx.Process(target=_spin, args=(e,), daemon=True) for e in events]
    try:
        for p in procs:
            p.start()
        for e in events:
            if not e.wait(timeout=60):
                raise RuntimeError("busy machine: a spinning process did not start within 60 s")
        yield len(procs)
    finally:
        for p in procs:
            if p.pid is not None:
                p.terminate()
        for p in procs:
            if p.pid is not None:
                p.join(timeout=10)


def side_by_side(measures: dict[str, Callable[[], float]], repeats: int) -> dict[str, list[float]]:
    """Each measure once per repeat, in turn: figures of one repeat come from the same minute."""
    values: dict[str, list[float]] = {k: [] for k in measures}
    for _ in range(max(1, repeats)):
        for key, fn in measures.items():
            values[key].append(fn())
    return values


def _load() -> str:
    try:
        return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg()) + " (1, 5, 15 min)"
    except OSError:
        return "load average unknown"


def run_bench(quick: bool = False, repeats: int = 5) -> list[dict[str, Any]]:
    """Measure, print a markdown table and return its rows. ``quick``: a smoke run."""
    reps = 1 if quick else repeats
    n1, big, nb, ncp, nr, nv = (200, 64, 5, 2000, 3, 20) if quick else (20_000, 1024, 300, 50_000, 20, 300)
    mem_sizes = (64,) if quick else (1024, 16_384)
    pool = numba.config.NUMBA_NUM_THREADS
    threads = min(pool, cores())
    rows: list[dict[str, Any]] = []
    print(f"{cores()} CPUs, numba's pool {pool} thread(s); compiled kernels {default_threads()} by default "
          f"(SimParams().num_threads = {SimParams().num_threads!r}); {_load()} at the start")
    print("| measure | median | / CartPole | target | met |\n|---|---|---|---|---|")
    yard: dict[str, float] = {}

    yard_fns = {"raw": lambda: cartpole(ncp // 2), "vec": lambda: cartpole_vector(big, nv)}

    def row(what: str, value: float, unit: str, tgt: str = "", met: str = "", ratio: float | None = None,
            target: float | None = None) -> None:
        if quick:  # a smoke run's figures are not measurements
            tgt = met = ""
        text = "" if ratio is None else f"{ratio:.3f}"
        rows.append({"what": what, "value": value, "unit": unit, "target": target, "met": met, "ratio": text})
        shown = f"{value:.3f}" if unit == "x" else f"{value:,.1f}"
        print(f"| {what} | {shown} {unit} | {text} | {tgt} | {met} |", flush=True)

    def add(what: str, measure: Callable[[], float] | float, unit: str, target: float | None = None,
            lower: bool = False, versus: str | None = None, ratio_target: float | None = None) -> None:
        """One row; ``target`` an absolute figure, ``ratio_target`` a share of the ``versus`` yardstick.

        A row with a yardstick measures it again beside each repeat and reports the median of
        the repeat-by-repeat ratios: on a shared machine whose speed drifts within minutes, a
        ratio of two medians taken a minute apart measures the drift as much as the code.
        """
        if callable(measure):
            values, ratios = [], []
            for _ in range(reps):
                values.append(measure())
                if versus is not None:
                    ratios.append(values[-1] / yard_fns[versus]())
            value = float(np.median(values))
            ratio_value = float(np.median(ratios)) if ratios else None
        else:
            value, ratio_value = measure, None
        if ratio_target is not None:
            row(what, value, unit, f">= {ratio_target:.3g} x CartPole", "yes" if ratio_value >= ratio_target else "NO",
                ratio_value, target)
            return
        met = "" if target is None else ("yes" if (value <= target if lower else value >= target) else "NO")
        tgt = "" if target is None else ("<= " if lower else ">= ") + f"{target:,.0f}"
        row(what, value, unit, tgt, met, ratio_value, target)

    def vector_rows() -> None:
        """CartPole's vector env and the vector env by default, serial, with ``"auto"`` and on numba's
        threads, side by side in each repeat; the rows of each against CartPole."""
        got = side_by_side(_vector_measures(big, nb, nv, threads), reps)
        row(f"CartPole-v1 vector env, {big} envs, beside the next rows (yardstick)", float(np.median(got["vec"])),
            "steps/s")
        _vector_rows(row, got, big, "", threads)
        share = auto_threaded_share(big, nb)
        row(f"vector env, {big} farms: share of kernel calls num_threads='auto' ran threaded", 100.0 * share, "%")

    yard["raw"] = _median(lambda: cartpole(ncp), reps)
    add("CartPole-v1, raw steps (yardstick)", yard["raw"], "steps/s")
    yard["vec"] = _median(lambda: cartpole_vector(big, nv), reps)
    add(f"CartPole-v1 vector env, {big} envs (yardstick)", yard["vec"], "steps/s")
    add("core, 1 farm", lambda: core(1, n1), "farm steps/s", 100_000, versus="raw")
    add(f"core, {big} farms, default ({default_threads()})", lambda: core(big, nb), "farm steps/s", versus="vec",
        ratio_target=0.25)
    if SimParams().num_threads != 1:
        add(f"core, {big} farms, num_threads=1 (serial)", lambda: core(big, nb, SimParams(num_threads=1)),
            "farm steps/s", versus="vec")
    if SimParams().num_threads != "auto":
        add(f"core, {big} farms, num_threads='auto'", lambda: core(big, nb, SimParams(num_threads="auto")),
            "farm steps/s", versus="vec")
    if threads > 1:
        add(f"core, {big} farms, num_threads={threads}", lambda: core(big, nb, SimParams(num_threads=threads)),
            "farm steps/s", versus="vec")
    add("core, 1 farm, 2 physics substeps", lambda: core(1, n1, SimParams(n_substeps=2)), "farm steps/s", versus="raw")
    add("core, 1 farm, direction turn and a turbine out", lambda: core(1, n1, cond=farm_conditions(1, **_events(1))),
        "farm steps/s", versus="raw")
    add("core, 1 farm, Jensen wake", lambda: core(1, n1, SimParams(wake=_jensen())), "farm steps/s", versus="raw")
    add("core, 1 farm 5 x 5 at 5 D", lambda: core(1, n1 // 4, cond=farm_conditions(1, 5, 5)), "farm steps/s", versus="raw")
    add("core, 1 farm of 80 (10 x 8 at 7 D, Horns Rev 1 size)",
        lambda: core(1, max(n1 // 40, 50), cond=farm_conditions(1, 10, 8, 7.0, 10.0)), "farm steps/s", versus="raw")
    add(f"core, {big // 16} farms of 80",
        lambda: core(big // 16, max(nb // 10, 5), cond=farm_conditions(big // 16, 10, 8, 7.0, 10.0), episode_s=200.0),
        "farm steps/s", versus="vec")
    add("core, 1 farm, numpy reference", lambda: core(1, max(n1 // 10, 100), SimParams(backend="numpy")),
        "farm steps/s", versus="raw")
    add(f"core, {big} farms, numpy reference", lambda: core(big, max(nb // 5, 5), SimParams(backend="numpy")),
        "farm steps/s", versus="vec")
    for n in mem_sizes:
        add(f"core state per farm at {n:,} farms (3 x 3, 1000 s)", core_state_kb_per_farm(n), "kB", 64, lower=True)
    add("core reset to steady state, 1 farm", lambda: core_reset_ms(1), "ms", 50, lower=True)
    if not quick:
        add("first wake tick from a fresh process, empty numba cache (compile)", first_step_s(cold=True), "s")
        add("first wake tick from a fresh process, numba cache on disk", _median(lambda: first_step_s(cold=False), 3), "s")
    add("single env via gymnasium.make", lambda: single_env(n1 // 4), "steps/s", versus="raw", ratio_target=1 / 6)
    vector_rows()
    add("PettingZoo parallel env", lambda: parallel(n1 // 4), "steps/s", 10_000, versus="raw")
    add("env reset, paper_13", lambda: env_reset_ms("paper_13", nr), "ms", 20, lower=True)
    add("env reset, train_3x3 (draw + fluctuations)", lambda: env_reset_ms("train_3x3", nr), "ms", 20, lower=True)
    add("render rgb_array, 960 x 400 (step + frame)", lambda: render_fps(5 if quick else 100), "frames/s", 30)
    busy_rows(row, reps, big, nb, nv, threads)
    share = ppo_env_share(4096 if quick else None, 1 if quick else 3)
    if share is None:
        print("(PPO training share: needs the [train] extra)")
    else:
        steps = share["steps"]
        add(f"PPO training, shipped config, {steps:,} steps: time inside the env", share["env"], "%", 10, lower=True)
        add("PPO training, the same runs: time inside the env's compiled kernels", share["kernels"], "%")
        add("PPO training, the same runs: farm steps/s (outside evaluations)", share["steps_per_s"],
            "farm steps/s")
    print(f"({_load()} at the end)")
    if quick:
        print("(quick run: a smoke test, the figures are not representative)")
    return rows


def default_threads() -> str:
    """What the default ``SimParams.num_threads`` is, for the rows' names."""
    n = SimParams().num_threads
    return "serial" if n == 1 else ("auto" if n == "auto" else f"{n} threads")


def _vector_measures(big: int, nb: int, nv: int, threads: int) -> dict[str, Callable[[], float]]:
    """CartPole's vector env, and the vector env by default, serial, with ``"auto"`` (unless that is the
    default) and (on a pool of 2 or more) on ``threads`` threads."""
    measures = {"vec": lambda: cartpole_vector(big, nv), "default": lambda: vector_env(big, nb),
                "serial": lambda: vector_env(big, nb, num_threads=1)}
    if SimParams().num_threads != "auto":
        measures["auto"] = lambda: vector_env(big, nb, num_threads="auto")
    if threads > 1:
        measures["threads"] = lambda: vector_env(big, nb, num_threads=threads)
    return measures


def _vector_rows(row: Callable[..., None], got: dict[str, list[float]], big: int, label: str, threads: int) -> None:
    """The rows of :func:`_vector_measures`' figures: each against CartPole, and against serial in the same
    repeat."""
    ratio = {k: [v / c for v, c in zip(got[k], got["vec"])] for k in got}

    def vs_serial(key: str) -> float:
        return float(np.median([a / b for a, b in zip(got[key], got["serial"])]))

    r = float(np.median(ratio["default"]))
    row(f"vector env, {big} farms{label}, default ({default_threads()})", float(np.median(got["default"])),
        "farm steps/s", ">= 0.25 x CartPole", "yes" if r >= 0.25 else "NO", r)
    names = {"serial": "num_threads=1 (serial)", "auto": "num_threads='auto'", "threads": f"num_threads={threads}"}
    for key in ("serial", "auto", "threads"):
        if key not in got:
            continue
        row(f"vector env, {big} farms{label}, {names[key]}", float(np.median(got[key])), "farm steps/s", "", "",
            float(np.median(ratio[key])))
        if key == "serial":  # busy, the check is on the figures stepped in turn (busy_rows)
            row(f"vector env, {big} farms{label}: default / serial", vs_serial("default"), "x")
        else:
            row(f"vector env, {big} farms{label}: {names[key]} / serial", vs_serial(key), "x")


def busy_rows(row: Callable[..., None], reps: int, big: int, nb: int, nv: int, threads: int) -> None:
    """The "busy machine" rows: with one CPU-bound process per core beside them, the measures of
    :func:`_vector_measures` side by side. The default must not fall below serial: checked on the two
    stepped in turn (:func:`vector_env_pair`; the 0.9 allows for the noise left)."""
    with busy_machine() as n:
        label = f", busy ({n} spinning processes)"
        got = side_by_side(_vector_measures(big, nb, nv, threads), reps)
        share = max(auto_threaded_share(big, nb) for _ in range(max(1, reps)))
        paired = float(np.median([vector_env_pair(big, nb) for _ in range(max(1, reps))]))
    row(f"CartPole-v1 vector env, {big} envs{label} (yardstick)", float(np.median(got["vec"])), "steps/s")
    _vector_rows(row, got, big, label, threads)
    row(f"vector env, {big} farms{label}: default / serial, stepped in turn 10 steps at a time", paired, "x",
        ">= 0.9 (never below serial)", "yes" if paired >= 0.9 else "NO")
    row(f"vector env, {big} farms{label}: share of kernel calls num_threads='auto' ran threaded, most of {reps} runs",
        100.0 * share, "%", "0 (never threads on busy cores)", "yes" if share == 0.0 else "NO")


def ppo_env_share(steps: int | None, repeats: int) -> dict[str, float] | None:
    """The medians over ``repeats`` trainings of the shipped PPO config (for ``steps`` timesteps, its
    own budget for None) of the shares of training time inside the env and inside its compiled
    kernels (%; :func:`agents.profile_training.env_split`) and of its farm steps/s; None without
    the [train] extra."""
    try:
        from agents.profile_training import env_split
        from agents.train import resolve_args
        import stable_baselines3  # noqa: F401
    except ImportError:
        return None
    steps = resolve_args("ppo", "ppo").total_timesteps if steps is None else steps
    runs = [env_split("ppo", steps) for _ in range(max(1, repeats))]
    out = {key: 100.0 * float(statistics.median(r[key] for r in runs)) for key in ("env", "kernels")}
    out["steps_per_s"] = float(statistics.median(r["env_steps_per_s"] for r in runs))
    out["steps"] = steps
    return out


def _jensen():
    from ..core.wake import WakeParams

    return WakeParams(velocity_model="jensen")


if __name__ == "__main__":
    run_bench()
