"""The leaderboard: every policy on the same scenarios and seeds, scored against the paper's controller.

:func:`run_leaderboard` runs the policies that act in the same env on every scenario of a farm
layout and episode length as one batch (:func:`~apc_env.evaluation.evaluate_policies_together`:
all their farms and seeds in one vector env, one call of each policy per control step on its own
rows), the baselines' jobs, then the agents', spread over worker processes (:func:`group_jobs`);
``manifest.json`` records the time of each phase.
The reference policy (``ccl_tcl``) always runs: every run's primary score is taken against
the reference's anchor, its mean over its runs on the same scenario and seeds
(:class:`apc_env.scoring.Anchor`, :mod:`apc_env.app.results`); the paired tables then take
each policy's score minus the reference's on the same scenario and seed. It writes into ``out_dir``:

- ``leaderboard.md``: the primary score per tier on the held-out test set (mean and
  stratified bootstrap 95 % CI), the reproduction group (the paper's scenarios) apart, then
  per scenario every policy ranked by score with every metric as mean ± 95 % CI;
- ``results.csv``: one row per run: identity, provenance (tier, group, env id, versions,
  suite, scenario hash, score version, backend), the score and every scalar metric;
- ``runs/{scenario}/{policy}_seed{seed}.json``: the results JSON of each run, written as
  soon as its pair is done and completed with its score at the end;
- ``plots/{scenario}.png`` and ``plots/overview.png``;
- ``manifest.json``: what is being run (written first, ``"status": "running"``), then what
  was run, with which code version, and how long it took (``"status": "complete"``).

The folder belongs to one leaderboard: a non-empty ``out_dir`` is refused unless
``resume`` (continue the leaderboard whose ``manifest.json`` is there: only the missing
pairs run, and the tables equal an uninterrupted run's) or ``force`` (delete the files
above first, keep anything else). A resume compares what it continues with what it was
given, and refuses in one line when anything differs (:data:`PLAN_KEYS`): the package,
env, score and suite versions, the policies (a baseline by name, an agent by its resolved
model folder and the SHA-256 of its files: ``ars=runs/seed1001`` is not ``ars=runs/seed1``,
and a model file changed since is not the same agent), each scenario's hash
(:func:`apc_env.evaluation.scenario_hash`: a scenario file edited between the runs is
refused, not mixed into one table), and the seeds; every kept run's JSON must carry the
same scenario hash and versions. The workers run the scenarios as they were checked and
hashed (the loaded objects, not the files again). Every file is written whole or not at
all (:func:`apc_env.safeio.atomic_output`): a failed write leaves the previous file.
Ctrl-C (SIGINT to the process group) stops within seconds: the workers ignore SIGINT and
are terminated by the parent, every finished pair's JSONs are already on disk, and
:class:`LeaderboardInterrupted` says how many pairs finished.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import time
from collections.abc import Callable, Collection, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from multiprocessing import get_context
from pathlib import Path
from typing import Any


from .. import __version__
from ..registration import ENV_IDS
from ..evaluation import ENV_ID, META_KEYS, check_evaluation_memory, check_seeds, evaluation_nbytes, plans, scenario_hash
from ..metrics import METRIC_KEYS
from ..safeio import UnsafeFileError, excerpt, read_regular, write_atomic
from ..scenario import SUITE_ID, Scenario, list_scenarios, load_scenario
from ..scoring import REFERENCE_POLICY, SCORE_VERSION
from ..evaluation import batch_key
from .jobs import evaluate_group_job
from .results import RUN_KEYS, add_scores, leaderboard_markdown, summarize, write_results_csv
from .specs import cannot_act, check_name, identity, parse_spec

__all__ = [
    "DEFAULT_SEEDS",
    "LeaderboardInterrupted",
    "OWNED",
    "PAPER_SCENARIOS",
    "RUN_KEYS",
    "check_leaderboard",
    "check_out_dir",
    "default_policies",
    "default_scenarios",
    "run_leaderboard",
    "write_pareto_plots",
]

PAPER_SCENARIOS: tuple[str, ...] = ("paper_12.25", "paper_12.75", "paper_13", "paper_14")
"""The paper's four scenarios (Gonzalez Silva et al., ECC 2021, section IV-B): the reproduction group."""

DEFAULT_SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)
"""Seeds of the default leaderboard: five runs stand behind every mean."""

_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")

OWNED: tuple[str, ...] = ("runs", "plots", "leaderboard.md", "results.csv", "manifest.json")
"""What a leaderboard writes into its folder (and ``force`` deletes)."""
PLAN_KEYS: tuple[str, ...] = ("version", "env_id", "score_version", "suite", "policies", "policy_identities",
                              "scenarios", "scenario_hashes", "seeds")
"""The manifest entries a resumed leaderboard must share with the one it continues (recorded at the start)."""
MAX_MANIFEST_BYTES = 16 << 20
"""The largest ``manifest.json`` read by a resume (a default leaderboard's is about 10 kB)."""
MAX_RUN_JSON_BYTES = 1 << 20
"""The largest run JSON read by a resume (one is about 2 kB)."""


class LeaderboardInterrupted(KeyboardInterrupt):
    """Ctrl-C during a leaderboard: ``finished`` of ``total`` pairs are written in ``out_dir``."""

    def __init__(self, finished: int, total: int, out_dir: Path) -> None:
        super().__init__(f"{finished} of {total} (policy, scenario) pairs finished")
        self.finished, self.total, self.out_dir = finished, total, out_dir


def default_scenarios() -> list[str]:
    """The reproduction group (the paper's four scenarios), then every held-out test scenario."""
    return scenarios_in(("reproduction", "test"))


def scenarios_in(groups: Sequence[str]) -> list[str]:
    """The shipped scenarios of ``groups``, group after group, each group in file-name order."""
    group_of = {name: load_scenario(name).group for name in list_scenarios()}
    return [name for g in groups for name in group_of if group_of[name] == g]


def on_request_baselines() -> list[str]:
    """The baselines that run only when named (``on_request``: the privileged ``search``)."""
    from baselines import BASELINES

    return [n for n, cls in BASELINES.items() if getattr(cls, "on_request", False)]


def default_policies() -> list[str]:
    """Every baseline, the privileged oracle included (it is ranked apart), then the shipped agents
    (:func:`shipped_agents`); not the baselines that run on request only (``on_request``: the privileged
    ``search``, many times slower than the rest together; ``--policies search`` runs it, and its
    committed rows are read beside the others, :func:`apc_env.app.readme.committed_rows`)."""
    from baselines import BASELINES

    later = set(on_request_baselines())
    return [*(n for n in BASELINES if n not in later), *shipped_agents()]


SHIPPED_MODELS = Path(__file__).resolve().parents[2] / "models"
"""The shipped agents' folder (``models/`` of the repository)."""


def agents_left_out(folder: Path = SHIPPED_MODELS) -> bool:
    """Whether :func:`shipped_agents` leaves out the agents ``folder`` lists because the training extra (torch)
    is not installed in this Python (the CLI says so: the default leaderboard then runs the baselines alone)."""
    return (folder / "agents.txt").is_file() and importlib.util.find_spec("torch") is None


def shipped_agents(folder: Path = SHIPPED_MODELS) -> list[str]:
    """The shipped agents as ``NAME=PATH`` specs: each configuration ``models/NAME/`` (listed in its
    ``agents.txt``: the run that represents it, e.g. ``seed1``), named after the configuration; none if
    the folder or the training extra (torch) is missing."""
    index = folder / "agents.txt"
    if not index.is_file() or agents_left_out(folder):
        return []
    out = []
    for line in index.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, run = line.split("=", 1) if "=" in line else (Path(line).parts[0], line)
            out.append(f"{name.strip()}={folder / run.strip()}")
    return out


# --------------------------------------------------------------------------- running


_evaluate_group = evaluate_group_job
"""Policies on scenarios of one farm layout and episode length, every (policy, scenario, seed) in one batch
(:func:`apc_env.app.jobs.evaluate_group_job`)."""

JOB_BYTES = 400_000_000
"""The evaluation memory one job may take (:func:`apc_env.evaluation.evaluation_nbytes`, an upper bound): the
policies of one group share one env up to it (a 3 x 3 group of 14 scenarios x 5 seeds takes 197 MB a policy)."""

Job = tuple[tuple[str, ...], tuple["str | Scenario", ...]]
"""A job: policy specs and the scenarios they all run on, as one batch."""


def group_jobs(pairs: Sequence[tuple[str, str | Scenario]], seeds: int = len(DEFAULT_SEEDS)) -> list[Job]:
    """The (policy, scenario) pairs as jobs of several policies on every scenario of a farm layout and episode
    length (:func:`apc_env.evaluation.batch_key`), each job one batch of ``seeds`` episodes per (policy,
    scenario) (:func:`apc_env.evaluation.evaluate_policies_together`): the policies that act in the same
    env and have the same scenarios share one, in jobs of at most :data:`JOB_BYTES` (as many policies as
    fit, and as few jobs as that allows, the policies spread evenly over them). Largest first (policies
    x farm steps x turbines), so that the last jobs to finish are short ones.

    A planner (a baseline with the ``bind`` hook, :func:`apc_env.evaluation.bind_planner`: the
    privileged ``search``) runs alone, one scenario per job: its random candidates are drawn for the
    batch as a whole, so its runs are those of the scenario alone only in a batch of that scenario."""
    planner = {p: _plans(p) for p in dict.fromkeys(p for p, _ in pairs)}  # each spec parsed once
    env_of = {p: repr(parse_spec(p).env_kwargs) for p in planner}  # policies of equal keywords share an env
    by_policy: dict[tuple, list[str | Scenario]] = {}
    loaded: dict[int, Scenario] = {}
    for policy, scenario in pairs:
        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        loaded[id(scenario)] = sc
        key = (policy, *batch_key(sc)) + ((sc.name,) if planner[policy] else ())
        by_policy.setdefault(key, []).append(scenario)
    shared: dict[tuple, tuple[list[str | Scenario], list[str]]] = {}
    for key, group in by_policy.items():
        policy = key[0]
        names = tuple(loaded[id(sc)].name for sc in group)
        alone = (policy,) if planner[policy] else ()
        shared.setdefault((env_of[policy], *key[1:], names, *alone), (group, []))[1].append(policy)
    jobs: list[Job] = []
    cost: list[float] = []
    for group, policies in shared.values():
        scs = [loaded[id(sc)] for sc in group]
        n_jobs = -(-len(policies) * sum(evaluation_nbytes(sc, seeds) for sc in scs) // JOB_BYTES)
        for chunk in _even_chunks(policies, min(max(n_jobs, 1), len(policies))):
            jobs.append((tuple(chunk), tuple(group)))
            cost.append(len(chunk) * sum(sc.n_steps * sc.n_turbines for sc in scs))
    order = sorted(range(len(jobs)), key=lambda i: -cost[i])
    return [jobs[i] for i in order]


def _even_chunks(items: Sequence[str], n: int) -> list[list[str]]:
    """``items`` in ``n`` contiguous chunks whose sizes differ by at most one."""
    size, extra = divmod(len(items), n)
    bounds = [0]
    for i in range(n):
        bounds.append(bounds[-1] + size + (1 if i < extra else 0))
    return [list(items[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]


def _plans(policy: str) -> bool:
    """Whether the policy spec names a baseline that plans on the simulator (has the ``bind`` hook)."""
    name = parse_spec(policy).baseline
    if name is None:
        return False
    from baselines import BASELINES

    return plans(BASELINES[name])


def _ignore_sigint() -> None:
    """Worker initializer: Ctrl-C is the parent's to handle (it terminates the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Set the BLAS/OpenMP thread counts to 1 for the worker processes started inside.

    Spawned workers copy the parent's environment when they start, before they import
    numpy, so this is the place to set them (an initializer would be too late).
    """
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: "1" for k in _THREAD_VARS})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextmanager
def _sigint_handled(handler: Any) -> Iterator[Any]:
    """SIGINT goes to ``handler`` inside (in the main thread); yields the handler it replaced, or None
    outside the main thread (where signals cannot be set and nothing changes)."""
    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread
        yield None
        return
    try:
        yield previous
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT inside (in the main thread): processes spawned here start ignoring it too,
    and a second Ctrl-C cannot break a cleanup."""
    with _sigint_handled(signal.SIG_IGN):
        yield


@contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold a Ctrl-C that arrives inside until the block is done, then act on it (in the main thread):
    a job's results files are written whole, every pair with all its seeds."""
    held: list[Any] = []
    with _sigint_handled(lambda signum, frame: held.append(frame)) as previous:
        yield
    if held:
        if callable(previous):
            previous(signal.SIGINT, held[0])
        elif previous != signal.SIG_IGN:
            raise KeyboardInterrupt


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and terminate the workers now (their jobs are lost, not waited for)."""
    with _sigint_ignored():
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            p.terminate()
        for p in processes:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()
                p.join(timeout=1)


@contextmanager
def _worker_pool(workers: int, n_jobs: int) -> Iterator[ProcessPoolExecutor | None]:
    """The leaderboard's ``workers`` spawned processes for ``n_jobs`` jobs (None: run in this process), kept for
    the jobs and then the plots; on any exception inside (KeyboardInterrupt included) they are stopped at once.

    The pool spawns a worker when a job finds none idle, at any submit: the pool lives inside the workers' thread
    variables (:func:`_single_threaded_children`), and every submit goes through :func:`_submit`.
    """
    if workers <= 1 or n_jobs == 0:
        yield None
        return
    with _single_threaded_children():
        with _sigint_ignored():
            pool = ProcessPoolExecutor(max_workers=min(workers, n_jobs), mp_context=get_context("spawn"),
                                       initializer=_ignore_sigint)
        try:
            yield pool
        except BaseException:
            _stop_pool(pool)
            raise
    pool.shutdown(wait=True)


def _submit(pool: ProcessPoolExecutor, fn: Callable[..., Any], *args: Any) -> Any:
    """``pool.submit(fn, *args)`` with SIGINT ignored while a worker it may spawn starts."""
    with _sigint_ignored():
        return pool.submit(fn, *args)


def _run_jobs(jobs: Sequence[tuple[str, str | Scenario]], seeds: tuple[int, ...],
              on_done: Callable[[list[dict[str, Any]]], None], pool: ProcessPoolExecutor | None = None,
              ray: str | None = None, seeds_per_task: int | None = None,
              phases: Sequence[Callable[[str], bool]] | None = None,
              on_phase: Callable[[int], None] | None = None, workers: int = 1) -> None:
    """Run the pairs (in this process, on ``pool`` (:func:`_worker_pool`), or as Ray tasks on ``workers`` CPUs
    when ``ray`` is an address, :mod:`apc_env.app.ray_backend`); ``on_done(rows)`` per finished job.

    In this process and on the pool, the pairs run as :func:`group_jobs` (one batch per farm layout and
    episode length for the policies of one env, in jobs of at most :data:`JOB_BYTES`). ``phases``: tests on the policy spec splitting the jobs into phases
    run one after the other on the same pool (``on_phase(i)`` when phase i's jobs are all done);
    by default one phase. Ray runs one task per pair (or seed chunk), all at once.

    On any exception in the parent (KeyboardInterrupt included) or in a job, the exception propagates
    (the pool's owner stops it at once); what ``on_done`` received is kept.
    """
    if ray is not None:
        from .ray_backend import run_jobs

        run_jobs(jobs, seeds, on_done, address=ray, num_cpus=workers, seeds_per_task=seeds_per_task)
        return
    stages = _stages(jobs, phases or [lambda policy: True], len(seeds))
    for i, stage in enumerate(stages):
        if pool is None:
            for p, group in stage:
                on_done(_evaluate_group(p, group, seeds))
        else:
            futures = [_submit(pool, _evaluate_group, p, group, seeds) for p, group in stage]
            for fut in as_completed(futures):
                on_done(fut.result())
        if on_phase is not None:
            on_phase(i)


def _stages(jobs: Sequence[tuple[str, str | Scenario]], phases: Sequence[Callable[[str], bool]],
            n_seeds: int) -> list[list[Job]]:
    """The pairs of each phase (the first test a pair's policy passes), each phase as :func:`group_jobs`."""
    return [group_jobs([job for job in jobs if test(job[0]) and not any(t(job[0]) for t in phases[:i])], n_seeds)
            for i, test in enumerate(phases)]


PHASES: dict[str, Callable[[str], bool]] = {"baselines": lambda p: parse_spec(p).baseline is not None,
                                            "agents": lambda p: True}
"""The leaderboard's phases, in order, each a test on a policy spec: the baselines' jobs, then the agents' (the
rest); ``manifest.json`` times each."""


def _check_inputs(
    policies: Sequence[str], scenarios: Sequence[str | Scenario], seeds: Sequence[int]
) -> tuple[list[str], list[Scenario]]:
    """Policy names and the loaded scenarios, checked before any worker starts (ValueError)."""
    if not policies:
        raise ValueError("policies: at least one policy is needed")
    if not scenarios:
        raise ValueError("scenarios: at least one scenario is needed")
    check_seeds(seeds)
    names = [parse_spec(p).name for p in policies]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(
            f"policies: two policies would both be called {dup[0]!r} (a saved agent is named by its run "
            "folder): label them NAME=PATH, e.g. ppo=runs/ppo"
        )
    loaded = [load_scenario(s) for s in scenarios]
    scenario_names = [check_name(sc.name, "scenario") for sc in loaded]
    dup = sorted({n for n in scenario_names if scenario_names.count(n) > 1})
    if dup:
        raise ValueError(f"scenarios: two scenarios are both called {dup[0]!r}")
    return names, loaded


def _run_path(out: Path, scenario: str, policy: str, seed: int) -> Path:
    """Where a run's JSON goes; never outside ``out`` (names are plain, and this checks it again)."""
    path = out / "runs" / scenario / f"{policy}_seed{seed}.json"
    if not path.resolve().is_relative_to(out.resolve()):
        raise RuntimeError(f"{path} would be outside {out}")
    return path


def _write_json(path: Path, data: Any) -> None:
    """Write a JSON file whole or not at all (:func:`apc_env.safeio.write_atomic`)."""
    write_atomic(path, json.dumps(data, indent=2) + "\n")


def _read_json(path: Path, max_bytes: int, what: str) -> Any:
    """A JSON file of the folder being resumed (a regular file of at most ``max_bytes``); ValueError naming it."""
    try:
        return json.loads(read_regular(path, max_bytes, what))
    except UnsafeFileError as err:
        raise ValueError(f"--resume: {err}: delete it, or start again with --force") from None
    except ValueError:
        raise ValueError(f"--resume: {path} is not readable JSON: delete it, or start again with --force") from None


def _describe(value: Any) -> str:
    """A plan entry for a message: a short excerpt."""
    return excerpt(value, 100)


def _plan_difference(saved: dict[str, Any], plan: dict[str, Any]) -> str | None:
    """How ``saved`` (the manifest of the leaderboard being resumed) differs from ``plan``: the first
    entry of :data:`PLAN_KEYS` that differs, said for a reader; None when they agree."""
    for key in PLAN_KEYS:
        was, now = saved.get(key), plan[key]
        if was == now:
            continue
        if key not in saved:
            return f"its manifest.json has no {key} (written by an older apc-bench)"
        if key == "policy_identities" and isinstance(was, dict):
            for name, ident in now.items():
                old = was.get(name)
                if old == ident or not isinstance(old, dict):
                    continue
                if old.get("path") != ident.get("path") or old.get("baseline") != ident.get("baseline"):
                    return (f"policy {name!r} = {_describe(old.get('path') or old.get('baseline'))}, not "
                            f"{_describe(ident.get('path') or ident.get('baseline'))}")
                return (f"policy {name!r} of model files sha256 {str(old.get('model_sha256'))[:12]}..., but "
                        f"{_describe(ident['path'])} now holds {str(ident.get('model_sha256'))[:12]}... (its files "
                        "changed)")
        if key == "scenario_hashes" and isinstance(was, dict):
            for name, digest in now.items():
                if name in was and was[name] != digest:
                    return (f"scenario {name!r} of hash {_describe(was[name])}, but it now has hash {digest} (its "
                            "file or an override changed)")
        return f"{key} {_describe(was)}, not {_describe(now)}"
    return None


def check_out_dir(out: Path, plan: dict[str, Any], resume: bool, force: bool) -> None:
    """The output folder's state against ``resume`` / ``force`` (ValueError, before any work; see the module docstring)."""
    if resume and force:
        raise ValueError("--resume and --force: give one (continue the leaderboard there, or replace it)")
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: an existing file, not a folder")
    entries = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    if resume:
        manifest = out / "manifest.json"
        if not manifest.exists():
            raise ValueError(f"--resume: {out} holds no leaderboard to resume (no manifest.json): drop --resume")
        saved = _read_json(manifest, MAX_MANIFEST_BYTES, "manifest")
        if not isinstance(saved, dict):
            raise ValueError(f"--resume: {manifest} is not a leaderboard's manifest: start again with --force")
        why = _plan_difference(saved, plan)
        if why is not None:
            raise ValueError(f"--resume: {out} was started with {why}: give the same policies, scenarios and seeds "
                             "(and apc-bench), or another --out")
    elif entries and not force:
        raise ValueError(f"--out {out} is not empty ({entries[0]}{', ...' if len(entries) > 1 else ''}): add --resume "
                         "to continue the leaderboard there, --force to replace its results, or give another folder")


def _clear_owned(out: Path) -> None:
    for name in OWNED:
        path = out / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


def _finished(out: Path, policy: str, scenario: str, seeds: tuple[int, ...],
              digest: str) -> list[dict[str, Any]] | None:
    """The saved runs of a pair, if every seed's JSON is there and is this leaderboard's (the same scenario
    ``digest``, versions and keys); else None."""
    rows = []
    for seed in seeds:
        path = _run_path(out, scenario, policy, seed)
        if not path.exists():
            return None
        data = _read_json(path, MAX_RUN_JSON_BYTES, "run JSON")
        keys = set(data) - {"score"} if isinstance(data, dict) else set()
        ok = (keys == {*RUN_KEYS, *META_KEYS, *METRIC_KEYS} and data["policy"] == policy
              and data["scenario"] == scenario and data["seed"] == seed and data["env_id"] in ENV_IDS
              and data["version"] == __version__ and data["suite"] == SUITE_ID
              and data["score_version"] == SCORE_VERSION and data["scenario_hash"] == digest)
        if not ok:
            raise ValueError(f"--resume: {path} is not a result of this leaderboard: delete it to run it again")
        rows.append(data)
    return rows


def _with_reference(policies: Sequence[str]) -> list[str]:
    """The policies as strings, the score's reference policy added at the end if missing (the anchor of every score)."""
    out = [str(p) for p in policies]
    return out if REFERENCE_POLICY in out else [*out, REFERENCE_POLICY]


def check_leaderboard(scenarios: Sequence[str | Scenario], seeds: Sequence[int], policies: Sequence[str],
                      out_dir: str | Path, workers: int = 2, *, resume: bool = False, force: bool = False,
                      ray: str | None = None, seeds_per_task: int | None = None) -> dict[str, Any]:
    """Every check of a leaderboard before any work (ValueError; MemoryError for a batch that would not fit):
    workers, the Ray address (ray installed), policies and their names, scenarios, seeds, the memory of one
    pair's batch, the output folder's state and, with ``resume``, that the leaderboard there is this one;
    returns the plan that ``manifest.json`` records."""
    return _prepare(scenarios, seeds, policies, out_dir, workers, resume=resume, force=force, ray=ray,
                    seeds_per_task=seeds_per_task)[0]


def _prepare(scenarios: Sequence[str | Scenario], seeds: Sequence[int], policies: Sequence[str],
             out_dir: str | Path, workers: int = 2, *, resume: bool = False, force: bool = False,
             ray: str | None = None, seeds_per_task: int | None = None) -> tuple[dict[str, Any], list[Scenario]]:
    """:func:`check_leaderboard`'s plan, and the scenarios as loaded, checked and hashed (what the jobs run)."""
    if workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers}")
    if ray is not None:
        from .ray_backend import check_ray

        check_ray(ray, seeds_per_task)
    policies = _with_reference(policies)
    policy_names, loaded = _check_inputs(policies, list(scenarios), list(seeds))
    seeds = check_seeds(seeds)
    for sc in loaded:  # one pair's batch (all its seeds) in one worker
        check_evaluation_memory(sc, len(seeds))
    plan = {"env_id": ENV_ID, "version": __version__, "score_version": SCORE_VERSION, "suite": SUITE_ID,
            "policies": policy_names, "policy_identities": {n: identity(p) for n, p in zip(policy_names, policies)},
            "scenarios": [sc.name for sc in loaded], "scenario_hashes": {sc.name: scenario_hash(sc) for sc in loaded},
            "seeds": seeds}
    check_out_dir(Path(out_dir), plan, resume, force)
    if resume:  # the results to keep must be this leaderboard's (ValueError now, not after work)
        for name, digest in plan["scenario_hashes"].items():
            for policy in policy_names:
                _finished(Path(out_dir), policy, name, tuple(seeds), digest)
    return plan, loaded


def run_leaderboard(
    scenarios: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    policies: Sequence[str] | None = None,
    out_dir: str | Path = "leaderboard",
    workers: int = 2,
    progress: bool = True,
    *,
    resume: bool = False,
    force: bool = False,
    ray: str | None = None,
    seeds_per_task: int | None = None,
) -> list[dict[str, Any]]:
    """Evaluate every policy on every scenario for every seed; write and return the results.

    ``scenarios``: names or YAML paths (default :func:`default_scenarios`); ``seeds``
    (default 0..4); ``policies``: baseline names or paths of saved agents (default all
    baselines; ``NAME=PATH`` names an agent, see :func:`apc_env.app.specs.parse_spec`). ``workers``
    processes share the (policy, scenario) jobs; 1 runs them in this process. ``resume``
    continues the leaderboard in ``out_dir``; ``force`` replaces it (see the module
    docstring; without either, ``out_dir`` must be empty or new). ``ray``: run the jobs as
    Ray tasks instead (:mod:`apc_env.app.ray_backend`): ``"local"`` starts a local cluster of
    ``workers`` CPUs, ``"auto"`` or ``"ray://HOST:PORT"`` joins one; ``seeds_per_task`` splits
    a pair's seeds into tasks of that many (default: all seeds in one task, as the pool). Returns one row per run
    (the results JSON with its ``score``), sorted by scenario, policy and seed. The reference
    policy is added if missing. Raises :class:`LeaderboardInterrupted` on Ctrl-C, after the
    workers stopped.
    """
    t0 = time.perf_counter()
    scenarios = list(default_scenarios() if scenarios is None else scenarios)
    seeds = tuple(check_seeds(DEFAULT_SEEDS if seeds is None else seeds))
    policies = _with_reference(default_policies() if policies is None else policies)
    workers = int(workers)
    plan, loaded = _prepare(scenarios, seeds, policies, out_dir, workers, resume=resume, force=force, ray=ray,
                            seeds_per_task=seeds_per_task)
    policy_names, scenario_names = plan["policies"], plan["scenarios"]
    out = Path(out_dir)
    name_of = dict(zip(policies, policy_names))
    jobs: list[tuple[str, Scenario]] = []
    skipped = []
    for sc in loaded:  # the scenarios as checked and hashed, not their files read again
        for p in policies:
            why = cannot_act(p, sc)
            if why is None:
                jobs.append((p, sc))
            else:
                skipped.append({"policy": p, "scenario": sc.name, "reason": why})

    runs: list[dict[str, Any]] = []
    pending = []
    for p, sc in jobs:
        done = _finished(out, name_of[p], sc.name, seeds, plan["scenario_hashes"][sc.name]) if resume else None
        if done is None:
            pending.append((p, sc))
        else:
            runs.extend(done)
    grouped = [job for stage in _stages(pending, list(PHASES.values()), len(seeds)) for job in stage]  # the jobs _run_jobs runs
    if ray is None:  # each job's batch: its policies on every scenario of a group with all its seeds, in one worker
        for group_policies, group in grouped:
            check_evaluation_memory(list(group) * len(group_policies), len(seeds))
    if force:
        _clear_owned(out)
    out.mkdir(parents=True, exist_ok=True)
    backend = {"backend": "process pool"} if ray is None else {"backend": "ray", "ray": ray}
    _write_json(out / "manifest.json", {"status": "running", **plan, "policy_specs": policies, "workers": workers,
                                        **backend})

    from tqdm import tqdm

    bar = tqdm(total=len(jobs), initial=len(jobs) - len(pending), desc="leaderboard", unit="pair",
               disable=not progress)

    def on_done(rows: list[dict[str, Any]]) -> None:
        with _sigint_deferred():  # a job (several pairs) is kept whole or not at all
            for r in rows:
                _write_json(_run_path(out, r["scenario"], r["policy"], r["seed"]), r)
            runs.extend(rows)
        bar.update(len(rows) // len(seeds))

    phase_names = list(PHASES)
    phases_s: dict[str, float] = {"plan": round(time.perf_counter() - t0, 2)}
    clock = [time.perf_counter()]

    def on_phase(i: int) -> None:
        now = time.perf_counter()
        phases_s[phase_names[i]] = round(now - clock[0], 2)
        clock[0] = now

    try:
        with _worker_pool(workers if ray is None else 1, len(grouped)) as pool:
            _run_jobs(pending, seeds, on_done, pool, ray, seeds_per_task,
                      phases=list(PHASES.values()), on_phase=on_phase,
                      workers=workers)
            if ray is not None:
                phases_s["jobs (ray)"] = round(time.perf_counter() - clock[0], 2)
            bar.close()
            t_tables = time.perf_counter()
            _write_tables(out, runs, policies, policy_names, scenario_names, seeds, skipped, pool)
            phases_s["tables"] = round(time.perf_counter() - t_tables, 2)
    except KeyboardInterrupt:
        raise LeaderboardInterrupted(len(runs) // len(seeds), len(jobs), out) from None
    finally:
        bar.close()

    wall = time.perf_counter() - t0
    manifest = {
        "status": "complete", **plan, "policy_specs": policies, "runs": len(runs), "workers": workers, **backend,
        "not_run": skipped, "resumed": resume, "wall_time_s": round(wall, 2), "phase_time_s": phases_s,
    }
    _write_json(out / "manifest.json", manifest)
    print(
        f"leaderboard: {len(runs)} runs ({len(policies)} policies x {len(scenarios)} scenarios x "
        f"{len(seeds)} seeds) in {wall:.1f} s with {workers} worker(s){'' if ray is None else ' on Ray ' + ray} "
        f"({', '.join(f'{k} {v:.1f} s' for k, v in phases_s.items())}); wrote {out}"
    )
    return runs


def _write_tables(out: Path, runs: list[dict[str, Any]], policies: Sequence[str], policy_names: Sequence[str],
                  scenario_names: Sequence[str], seeds: tuple[int, ...], skipped: list[dict[str, Any]],
                  pool: ProcessPoolExecutor | None = None) -> None:
    """Scores, then results.csv, leaderboard.md and the plots from every run (``runs`` is sorted and scored in place).

    With a ``pool``, its workers draw the plots while this process writes the JSONs and tables (matplotlib
    is most of this phase: 28 figures at about 0.5 s each on an idle machine)."""
    order_p = {n: i for i, n in enumerate(policy_names)}
    order_s = {n: i for i, n in enumerate(scenario_names)}
    runs.sort(key=lambda r: (order_s[r["scenario"]], order_p[r["policy"]], r["seed"]))
    add_scores(runs)
    specs = [parse_spec(p) for p in policies]
    privileged = {ps.name for ps in specs if ps.privileged}
    baselines = {ps.name for ps in specs if ps.baseline is not None}
    plots = _plot_tasks(runs, scenario_names, out / "plots", privileged)
    drawing = [] if pool is None else [_submit(pool, fn, *args) for fn, args in plots]
    for i, r in enumerate(runs):
        ordered = {k: r[k] for k in (*RUN_KEYS, *META_KEYS, "score")}
        runs[i] = {**ordered, **r}
        _write_json(_run_path(out, r["scenario"], r["policy"], r["seed"]), runs[i])
    write_results_csv(runs, out / "results.csv")
    text = leaderboard_markdown(runs, seeds=seeds, privileged=privileged, baselines=baselines)
    if skipped:
        text += "\n## Not run\n\n" + "".join(
            f"- `{parse_spec(k['policy']).name}` on `{k['scenario']}`: {k['reason']}\n" for k in skipped)
    write_atomic(out / "leaderboard.md", text)
    if pool is None:
        for fn, args in plots:
            fn(*args)
    for fut in drawing:
        fut.result()


def _plot_tasks(runs: Sequence[dict[str, Any]], scenario_names: Sequence[str], plot_dir: Path,
                privileged: Collection[str]) -> list[tuple[Callable[..., Path], tuple[Any, ...]]]:
    """The leaderboard's figures as (function, arguments) of :mod:`apc_env.app.plots`, plain data to draw anywhere:
    one per scenario, the overview, then the Pareto plots (:func:`write_pareto_plots`)."""
    from .plots import leaderboard_overview, leaderboard_scenario_bars

    summary = summarize(runs)
    tasks: list[tuple[Callable[..., Path], tuple[Any, ...]]] = [
        (leaderboard_scenario_bars, ([e for e in summary if e["scenario"] == name], plot_dir / f"{name}.png"))
        for name in scenario_names]
    tasks.append((leaderboard_overview, (summary, plot_dir / "overview.png")))
    return tasks + _pareto_tasks(runs, plot_dir, privileged)


def write_pareto_plots(rows: Sequence[dict[str, Any]], folder: Path, privileged: Collection[str]) -> list[Path]:
    """``pareto_{tier}.png`` and ``pareto_overall.png`` of the held-out test set (``validation_pareto_*`` of the
    validation scenarios) in ``folder``: tracking RMSE against thrust spread, the Pareto front marked
    (:func:`apc_env.app.plots.pareto_plot`)."""
    return [fn(*args) for fn, args in _pareto_tasks(rows, folder, privileged)]


def _pareto_tasks(rows: Sequence[dict[str, Any]], folder: Path,
                  privileged: Collection[str]) -> list[tuple[Callable[..., Path], tuple[Any, ...]]]:
    """:func:`write_pareto_plots`' figures as (function, arguments)."""
    from .plots import pareto_plot
    from .results import pareto_points

    tasks: list[tuple[Callable[..., Path], tuple[Any, ...]]] = []
    for group, prefix, label in (("test", "pareto", "held-out test set"), ("validation", "validation_pareto",
                                                                            "validation scenarios")):
        for tier, points in pareto_points(rows, group).items():
            what = "all tiers" if tier == "overall" else f"tier {tier}"
            n = len({r["scenario"] for r in rows if r.get("group") == group and (tier == "overall" or r["tier"] == tier)})
            title = (f"{label}, {what} ({n} scenarios): mean over scenarios and seeds\n"
                     "policies that act on every scenario of it; green: no other policy beats it on both axes")
            tasks.append((pareto_plot, (points, folder / f"{prefix}_{tier}.png", title, sorted(privileged))))
    return tasks
