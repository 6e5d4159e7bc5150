"""The one evaluation path: run a policy on a scenario for some seeds, record, score.

The CLI (``apc-bench evaluate``), the leaderboard, ``reproduce`` and the tests all call
:func:`evaluate`, so every policy — baseline or trained agent — is scored by the same code
on the same episodes. The seeds of one call run together as one batch of the native vector
env (sub-env i reset with seed ``seeds[i]``), and one ``predict`` call per control step
serves the whole batch. :func:`evaluate_together` runs several scenarios of one farm layout
and episode length as one batch the same way, one ``predict`` call per step for all of them
(the leaderboard's groups and the training-time evaluation of :mod:`agents.runner`); each
scenario's runs are bitwise those of :func:`evaluate` on it alone.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import __version__
from .core import check_memory
from .metrics import Trajectory, compute_metrics
from .envs.episodes import FARM_INFO_KEYS, INFO_KEYS, INTERFACE_KEYWORDS
from .safeio import write_atomic
from .registration import ENV_ID
from .scenario import SUITE_ID, Scenario, load_scenario
from .scoring import SCORE_VERSION, add_scores


RECORDED_KEYS = INFO_KEYS
"""The ``info`` entries kept in a recorded episode: every measurement the env reports (``apc_env.envs.episodes.INFO_KEYS``)."""
METRIC_INPUT_KEYS = (
    "power_w", "thrust_n", "saturated", "in_service", "pitch_deg", "farm_power_w", "farm_reference_w", "time_s",
)
"""The ``info`` entries the metrics need (recorded for every episode)."""


@dataclass
class RunResult:
    """One episode of one policy: identity, metrics, the suite it belongs to, and (optionally) the recorded arrays.

    ``meta`` ties the numbers to what produced them (:func:`run_meta`): the env id, the
    package version, the suite, a hash of the scenario, the score version and the
    simulator backend, so that numbers of different versions are never silently compared.
    """

    policy: str
    scenario: str
    seed: int
    metrics: dict[str, Any]
    record: dict[str, np.ndarray] | None = field(default=None, repr=False)
    meta: dict[str, Any] = field(default_factory=dict)
    episode_return: float | None = None
    """The sum of the env's rewards over the whole episode (its default reward: the score's per-step form)."""

    @property
    def env_id(self) -> str:
        return self.meta.get("env_id", ENV_ID)

    @property
    def version(self) -> str:
        return self.meta.get("version", __version__)

    def to_json(self) -> dict[str, Any]:
        """The results JSON: identity, provenance (:data:`META_KEYS`), then every metric."""
        return {"policy": self.policy, "scenario": self.scenario, "seed": self.seed, **self.meta, **self.metrics}

    def write_json(self, path: str | Path) -> None:
        """Write the results JSON whole or not at all (:func:`apc_env.safeio.write_atomic`)."""
        write_atomic(path, json.dumps(self.to_json(), indent=2) + "\n")


META_KEYS = ("tier", "group", "env_id", "version", "suite", "scenario_hash", "score_version", "backend", "numba_version")
"""Provenance of every result, after (policy, scenario, seed): the results JSON and CSV columns."""


def scenario_hash(scenario: Scenario) -> str:
    """A short hash of a resolved scenario (its file's content after overrides): equal hashes, equal episodes."""
    text = json.dumps(scenario.to_dict(), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_meta(scenario: Scenario, env: Any) -> dict[str, Any]:
    """The provenance of runs of ``scenario`` in ``env`` (see :data:`META_KEYS`)."""
    from .registration import ENV_IDS

    sim = env.model.sim
    backend = getattr(sim, "backend", "numpy")
    numba_version = None
    if backend != "numpy":
        import numba

        numba_version = numba.__version__
    env_id = next(k for k, v in ENV_IDS.items() if v == env.version)
    return {
        "tier": getattr(scenario, "tier", None), "group": getattr(scenario, "group", None), "env_id": env_id,
        "version": __version__, "suite": SUITE_ID, "scenario_hash": scenario_hash(scenario),
        "score_version": SCORE_VERSION, "backend": backend, "numba_version": numba_version,
    }


def check_seeds(seeds: Any) -> list[int]:
    """Seeds as ints; ValueError unless there is at least one, all distinct and non-negative integers
    (Gymnasium's ``reset(seed=...)`` takes no negative seed). The CLI and the leaderboard check here."""
    values = list(seeds)
    if not values:
        raise ValueError("seeds: at least one seed is needed")
    bad = [s for s in values if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0]
    if bad:
        raise ValueError(f"seeds: must be non-negative integers, got {bad[0]!r}")
    if len(set(values)) != len(values):
        raise ValueError(f"seeds: must be distinct, got {values}")
    return [int(s) for s in values]


def evaluation_nbytes(scenario: Scenario, n_farms: int, *, record: bool = False, sim: Any = None) -> int:
    """Bytes an evaluation of ``n_farms`` episodes of ``scenario`` in one batch needs, from shapes alone:
    the vector env's state (:func:`apc_env.envs.vector_env.batch_nbytes`) and the recorded ``info``
    arrays (every value counted as 8 bytes: an upper bound)."""
    from .envs.vector_env import batch_nbytes

    keep = RECORDED_KEYS if record else METRIC_INPUT_KEYS
    per_step = 8 * sum(1 if k in FARM_INFO_KEYS else scenario.n_turbines for k in keep)
    return batch_nbytes(n_farms, scenario, sim) + n_farms * scenario.n_steps * per_step


def check_evaluation_memory(scenarios: Scenario | Sequence[Scenario], n_seeds: int, *, record: bool = False,
                            sim: Any = None) -> None:
    """MemoryError (one line, with the figures: :func:`apc_env.core.check_memory`) if evaluating ``n_seeds``
    episodes of each scenario together (:func:`evaluation_nbytes`) would not fit; nothing is allocated."""
    bases = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
    nbytes = sum(evaluation_nbytes(b, n_seeds, record=record, sim=sim) for b in bases)
    longest = max(b.episode_s for b in bases)
    what = (f"evaluating {', '.join(b.name for b in bases)} ({n_seeds} episode{'s' if n_seeds != 1 else ''} "
            f"of {longest:g} s{' each' if len(bases) > 1 else ''}, {max(b.n_turbines for b in bases)} turbines)")
    check_memory(nbytes, what)


PolicyFactory = Callable[[Any], Any]
"""Builds a policy (anything with SB3's ``predict``) from an env's observation layout."""


def policy_factory(policy: PolicyFactory | Any) -> tuple[str, PolicyFactory]:
    """A (name, factory) pair for a policy object (anything with ``predict``) or a factory.

    The library resolves no names: a baseline's name or an agent's path becomes a factory
    in the application (:mod:`apc_env.app.specs`), which is where ``evaluate("ccl_tcl", ...)``
    of the quick start lives.
    """
    if isinstance(policy, (str, Path)):
        raise TypeError(
            f"policy: apc_env.evaluation.evaluate takes a policy or a factory, not the name {str(policy)!r}; "
            "use apc_env.app.evaluate to evaluate a baseline by name or a saved agent by path"
        )
    if isinstance(policy, type):  # a policy class: called with the layout, like any factory
        return getattr(policy, "name", policy.__name__), policy
    if hasattr(policy, "predict"):
        return getattr(policy, "name", type(policy).__name__), lambda layout: policy
    if callable(policy):
        return getattr(policy, "__name__", "policy"), policy
    raise TypeError(f"policy: expected a factory or an object with predict(), got {type(policy)}")


def evaluate(
    policy: PolicyFactory | Any,
    scenario: str | Scenario,
    seeds: list[int] | tuple[int, ...] = (0,),
    *,
    record: bool = False,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = False,
    reference: PolicyFactory | Any | Sequence[RunResult] | None = None,
) -> list[RunResult]:
    """Run ``policy`` for one episode of ``scenario`` per seed; return one result per seed.

    Metrics (:data:`apc_env.metrics.METRICS`) are computed over the scenario's evaluation
    window, from ``eval_start_s`` to the end. With ``record=True`` each result keeps the
    per-step ``info`` arrays of :data:`RECORDED_KEYS` (time on axis 0). ``reference`` adds the
    primary ``score`` of each run against the reference's anchor on the same scenario and seeds
    (:func:`apc_env.scoring.add_scores`, as the leaderboard scores): a policy or factory of the
    score's reference (``ccl_tcl``), run here on the same episodes, or that reference's results
    of an earlier call on this scenario and these seeds (to score several policies against one
    run of the reference: nothing is cached between calls).
    """
    results = evaluate_together(policy, [scenario], seeds, record=record, env_kwargs=env_kwargs,
                                progress=progress)[0]
    if reference is not None:
        base = load_scenario(scenario) if not isinstance(scenario, Scenario) else scenario
        kwargs = {**(getattr(policy, "env_kwargs", None) or {}), **(env_kwargs or {})}
        ref = _reference_runs(reference, base, check_seeds(seeds), kwargs, results[0].meta)
        rows = add_scores([{"policy": r.policy, "scenario": r.scenario, **r.metrics} for r in results],
                          reference_rows=[{"policy": r.policy, "scenario": r.scenario, **r.metrics} for r in ref])
        for r, row in zip(results, rows):
            r.metrics = {"score": row["score"], **r.metrics}
    return results


def batch_key(scenario: Scenario) -> tuple:
    """What scenarios must share to be evaluated as one batch (:func:`evaluate_together`): the farm
    layout, the control step and the episode length."""
    return repr(scenario.layout), scenario.control_dt_s, scenario.n_steps


def evaluate_together(
    policy: PolicyFactory | Any,
    scenarios: list[str | Scenario],
    seeds: list[int] | tuple[int, ...] = (0,),
    *,
    record: bool = False,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = False,
) -> list[list[RunResult]]:
    """:func:`evaluate` of one policy on several scenarios at once: ``[evaluate(policy, sc, seeds) for sc in
    scenarios]``, the same runs and metrics, stepped as **one batch**: one vector env whose sub-envs play
    every scenario's seeds (scenario after scenario; each sub-env exactly as in a batch of its scenario
    alone), the policy built once and called once per control step for the whole batch.

    The scenarios must share the farm layout and episode length (ValueError otherwise); a policy
    whose rows do not depend on one another (every baseline here) gives each scenario's runs
    bitwise as :func:`evaluate` of that scenario alone.
    """
    return evaluate_policies_together([policy], scenarios, seeds, record=record, env_kwargs=env_kwargs,
                                      progress=progress)[0]


def evaluate_policies_together(
    policies: Sequence[PolicyFactory | Any],
    scenarios: list[str | Scenario],
    seeds: list[int] | tuple[int, ...] = (0,),
    *,
    record: bool = False,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = False,
) -> list[list[list[RunResult]]]:
    """:func:`evaluate_together` of several policies in **one env**: ``[evaluate_together(p, scenarios, seeds)
    for p in policies]``, the same runs, with the farms of every policy stepped as one batch (policy
    after policy) and each policy called once per control step on its own rows, in the order and
    number they have alone. The env's cost per step, most of it fixed at the leaderboard's batch
    sizes, is then paid once for all of them.

    The policies must act in the same env (the same interface keywords: ``env_kwargs`` of a policy
    spec, e.g. an agent's action mode or the privileged observation; ValueError otherwise), and a
    planner (:func:`bind_planner`), which reads every row of the envs it is bound to, runs alone.
    A policy whose rows do not depend on one another (every baseline) gives each run bitwise as
    alone; a network's rows see the batch they had alone.
    """
    from .envs.vector_env import WakedFarmVectorEnv

    seeds = check_seeds(seeds)
    named = [policy_factory(p) for p in policies]
    bases = [load_scenario(sc) if not isinstance(sc, Scenario) else sc for sc in scenarios]
    if not named or not bases:
        raise ValueError(f"{'policies' if not named else 'scenarios'}: at least one is needed")
    env_kwargs = _shared_env_kwargs(policies, env_kwargs)
    check_evaluation_memory(bases * len(named), len(seeds), record=record, sim=env_kwargs.get("sim"))  # before allocating
    keep = RECORDED_KEYS if record else METRIC_INPUT_KEYS
    agents: list[Any] = []
    bound = False
    per_policy = len(seeds) * len(bases)
    # the env builds only the info it records, and refuses scenarios of other farm layouts or control steps
    env = WakedFarmVectorEnv(per_policy * len(named), scenario=[b for b in bases for _ in seeds] * len(named),
                             info_keys=keep, **env_kwargs)
    try:
        n_steps = _episode_length(env, bases)
        agents = _build_agents(named, env.obs_layout)
        bound = bind_planner(agents[0], [env])
        rec, returns, truncated = _run_episodes(env, agents, seeds * len(bases) * len(named), keep, n_steps,
                                                _steps(n_steps, progress, named, bases))
        if not np.all(truncated):
            late = sorted({bases[(i % per_policy) // len(seeds)].name for i in np.flatnonzero(~truncated)})
            raise RuntimeError(f"episode of {', '.join(late)} did not end after {n_steps} steps")
        drawn = env.scenarios
        metas = [run_meta(base, env) for base in bases]
    finally:
        if bound:
            agents[0].bind([])
        env.close()
    return [[_results(name, base, seeds, *_rows(rec, returns, drawn, i * per_policy + j * len(seeds), len(seeds)),
                      meta, env.obs_layout, record)
             for j, (base, meta) in enumerate(zip(bases, metas))]
            for i, (name, _) in enumerate(named)]


def _episode_length(env: Any, bases: list[Scenario]) -> int:
    """The control steps of the env's episodes (ValueError if its scenarios, with the env's overrides, differ)."""
    lengths = {sc.n_steps for sc in env.base_scenarios}
    if len(lengths) > 1:
        raise ValueError(f"scenarios: {', '.join(b.name for b in bases)} differ in episode length; evaluate them apart")
    return lengths.pop()


def _build_agents(named: list[tuple[str, PolicyFactory]], layout: Any) -> list[Any]:
    """Each factory's policy for ``layout``; ValueError if a planner (:func:`bind_planner`) is not alone."""
    agents = [factory(layout) for _, factory in named]
    planners = [name for (name, _), agent in zip(named, agents) if plans(agent)]
    if planners and len(agents) > 1:
        raise ValueError(f"policies: {planners[0]} plans on the simulator and must be evaluated alone")
    return agents


def _rows(rec: dict[str, np.ndarray], returns: np.ndarray, drawn: list[Scenario], start: int,
          n: int) -> tuple[dict[str, np.ndarray], np.ndarray, list[Scenario]]:
    """The recorded arrays, returns and drawn scenarios of the ``n`` farms from ``start``."""
    rows = slice(start, start + n)
    return {k: v[:, rows] for k, v in rec.items()}, returns[rows], drawn[rows]


def _shared_env_kwargs(policies: Sequence[Any], env_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """The env keywords every policy of one batch needs (their ``env_kwargs``, then the caller's): ValueError
    if two policies need different envs."""
    wanted = [getattr(p, "env_kwargs", None) or {} for p in policies]
    for w in wanted[1:]:
        if w != wanted[0]:
            raise ValueError(f"policies: they act in different envs ({wanted[0]} and {w}); evaluate them apart")
    return {**wanted[0], **(env_kwargs or {})}


def _steps(n_steps: int, progress: bool, named: list[tuple[str, Any]], bases: list[Scenario]) -> Any:
    """The control steps, with a progress bar if asked."""
    if not progress:
        return range(n_steps)
    from tqdm import tqdm

    return tqdm(range(n_steps), desc=f"{', '.join(n for n, _ in named)} on {', '.join(b.name for b in bases)}",
                unit="step", leave=False)


def _run_episodes(env: Any, agents: list[Any], seeds: list[int], keep: tuple[str, ...], n_steps: int,
                  steps: Any) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """Reset ``env`` with ``seeds``, step it with each agent acting on its equal block of rows (one ``predict``
    call per agent and step); the recorded ``info`` arrays (n_steps, B, ...), the returns and the last
    step's ``truncated``."""
    obs, info = env.reset(seed=seeds)
    rec = _record_buffers(info, keep, n_steps)
    returns = np.zeros(env.num_envs)
    block = env.num_envs // len(agents)
    rows = [slice(i * block, (i + 1) * block) for i in range(len(agents))]
    states: list[Any] = [None] * len(agents)
    start = np.ones(env.num_envs, dtype=bool)
    truncated = np.zeros(env.num_envs, dtype=bool)
    for k in steps:
        parts = []
        for i, agent in enumerate(agents):
            part, states[i] = agent.predict(obs[rows[i]], state=states[i], episode_start=start[rows[i]],
                                            deterministic=True)
            parts.append(part)
        action = np.concatenate(parts)
        start[:] = False
        obs, reward, _, truncated, info = env.step(action)
        returns += reward
        for key in keep:
            rec[key][k] = info[key]
    return rec, returns, truncated


def bind_planner(agent: Any, envs: list[Any]) -> bool:
    """The planner hook: give a policy that plans on the simulator (one with a ``bind`` method) the envs.

    ``agent.bind(envs)`` receives the vector envs whose sub-envs, concatenated in order, are the
    rows of every observation batch ``predict`` will see, before their first reset; a planner
    reads their exact state and future from them (``snapshot(farms)``: the privileged
    ``search``). ``agent.bind([])`` at the end releases them. Every other policy is untouched
    (returns False): it only ever sees observations.
    """
    if not plans(agent):
        return False
    agent.bind(list(envs))
    return True


def plans(policy: Any) -> bool:
    """Whether a policy (or its class) plans on the simulator: it has the ``bind`` hook of :func:`bind_planner`."""
    return callable(getattr(policy, "bind", None))


def _record_buffers(info: dict[str, Any], keep: tuple[str, ...], n_steps: int) -> dict[str, np.ndarray]:
    """Empty (n_steps, ...) arrays for the ``info`` entries ``keep``, shaped and typed as in ``info``."""
    return {k: np.empty((n_steps,) + np.shape(info[k]), dtype=np.asarray(info[k]).dtype) for k in keep}


def _results(name: str, base: Scenario, seeds: list[int], rec: dict[str, np.ndarray], returns: np.ndarray,
             scenarios: list[Scenario], meta: dict[str, Any], layout: Any, record: bool) -> list[RunResult]:
    """One :class:`RunResult` per seed from the recorded arrays of one scenario's batch."""
    results = []
    for i, seed in enumerate(seeds):
        sc = scenarios[i]
        traj = Trajectory(
            time_s=rec["time_s"][:, i],
            farm_reference_w=rec["farm_reference_w"][:, i],
            farm_power_w=rec["farm_power_w"][:, i],
            thrust_n=rec["thrust_n"][:, i],
            saturated=rec["saturated"][:, i],
            power_w=rec["power_w"][:, i],
            control_dt_s=sc.control_dt_s,
            pitch_deg=rec["pitch_deg"][:, i],
            in_service=rec["in_service"][:, i],
            regulation_base_w=sc.reference.base_fraction * sc.n_turbines * layout.rated_power_w,
        )
        metrics = compute_metrics(traj, eval_start_s=sc.eval_start_s)
        kept = {k: v[:, i].copy() for k, v in rec.items()} if record else None
        results.append(RunResult(name, base.name, seed, metrics, kept, meta, float(returns[i])))
    return results


def _reference_runs(reference: Any, scenario: Scenario, seeds: list[int], env_kwargs: dict[str, Any],
                    meta: dict[str, Any]) -> list[RunResult]:
    """The reference's runs on the same scenario, seeds and backend: run now (in the episodes' env keywords,
    not the policy's interface ones: the reference acts in its own mode), or checked to be those of an
    earlier call (ValueError if they are of another scenario, other seeds or another backend)."""
    if not _is_results(reference):
        kwargs = {k: v for k, v in env_kwargs.items() if k not in INTERFACE_KEYWORDS}  # the episodes only
        return evaluate(reference, scenario, seeds, env_kwargs=kwargs)
    runs = list(reference)
    by_seed = {r.seed: r for r in runs}
    for key in ("scenario_hash", "backend"):
        other = {r.meta.get(key) for r in runs} - {meta[key]}
        if other:
            raise ValueError(f"reference: runs of another {key.replace('_', ' ')} ({sorted(map(str, other))[0]}) than "
                             f"{scenario.name}'s ({meta[key]}): run the reference on the same scenario and backend")
    missing = [s for s in seeds if s not in by_seed]
    if missing:
        raise ValueError(f"reference: no run of seed {missing[0]} (the reference must run on the seeds scored: {seeds})")
    return [by_seed[s] for s in seeds]


def _is_results(reference: Any) -> bool:
    """Whether ``reference`` is a sequence of results (rather than a policy or a factory)."""
    return isinstance(reference, Sequence) and not isinstance(reference, str) and all(
        isinstance(r, RunResult) for r in reference) and len(reference) > 0
