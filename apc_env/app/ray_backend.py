"""Ray Core backend of the leaderboard and of ``apc-bench evaluate``: the same job, on a Ray cluster.

Nothing here schedules: each (policy, scenario, seed chunk) becomes one Ray task that calls
the process pool's job (:func:`apc_env.app.jobs.evaluate_job`), so a result is the
same number whichever backend computed it. The driver keeps what the process pool's parent
keeps: the progress bar, the results JSONs written as soon as a pair is done (``--resume``
continues after a Ctrl-C), the tables.

What is shipped to a task: the policy's spec string for a baseline; for a saved agent its
name and the raw bytes of its model folder's files (:mod:`agents.modelfile`, read through
:func:`agents.modelfile.read_model`, which refuses anything the format does not hold), put
once in Ray's object store and written by each worker into a folder of its own, where the
safe loader (:mod:`agents.loading`) reads them as from any disk; the scenario, resolved by
the driver (a YAML path need not exist on the workers' nodes); the seeds of the chunk.
Nothing of a user's file is unpickled; Ray serialises only the project's own objects.

``ray`` is imported lazily, only by the Ray commands: the library and the default install
never need it (``tests/test_layers.py``). Every node of a cluster needs the same apc-bench
installed (the results carry the package version, checked by the driver).
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .. import __version__
from ..evaluation import META_KEYS, RunResult
from ..scenario import Scenario, load_scenario
from ..scoring import REFERENCE_POLICY, add_scores

__all__ = ["LOCAL", "RAY_HINT", "RayConnectionError", "check_ray", "chunks", "cluster", "evaluate_on_ray", "run_jobs", "run_trials"]

LOCAL = "local"
"""``--ray`` without an address: start a local cluster of ``--workers`` CPUs for this command."""
RAY_HINT = "install the ray extra: pip install -e '.[ray]' in a separate venv (Ray pins gymnasium 1.2.2)"
_ADDRESS = re.compile(r"(auto|local|ray://[A-Za-z0-9_.\-\[\]:]+:\d+|[A-Za-z0-9_.\-]+:\d+)")
_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")
_POLL_S = 0.5
"""How often the driver wakes up while waiting for tasks (a Ctrl-C is seen within this)."""


def check_ray(address: str, seeds_per_task: int | None = None) -> str:
    """``address`` if it names a cluster and ray is installed; ValueError (one line) otherwise."""
    if importlib.util.find_spec("ray") is None:
        raise ValueError(f"--ray: ray is not installed here: {RAY_HINT}")
    if not _ADDRESS.fullmatch(address):
        raise ValueError(f"--ray: {address!r} is not a cluster address: give none (a local cluster), auto, "
                         "HOST:PORT or ray://HOST:PORT")
    if seeds_per_task is not None and seeds_per_task < 1:
        raise ValueError(f"--seeds-per-task: must be >= 1, got {seeds_per_task}")
    return address


class RayConnectionError(RuntimeError):
    """No Ray cluster at the address given (a user error: the CLI prints it as one line)."""


@contextmanager
def cluster(address: str, num_cpus: int) -> Iterator[None]:
    """Ray connected inside: a local cluster of ``num_cpus`` CPUs (:data:`LOCAL`), or the cluster at ``address``.

    A Ray already initialised in this process is used as it is (and left running).
    """
    import ray

    if ray.is_initialized():
        yield
        return
    options: dict[str, Any] = {"runtime_env": {"env_vars": {k: "1" for k in _THREAD_VARS}},
                               "log_to_driver": False, "configure_logging": False}
    try:
        if address == LOCAL:  # always a new local cluster, even where another runs (ray.init() would join it)
            ray.init(address="local", num_cpus=int(num_cpus), include_dashboard=False, **options)
        else:
            ray.init(address=address, **options)
    except ConnectionError as err:
        raise RayConnectionError(f"--ray {address}: cannot connect to a Ray cluster there "
                                 f"({' '.join(str(err).split())[:200]})") from err
    try:
        yield
    finally:
        ray.shutdown()


def chunks(seeds: Sequence[int], size: int | None) -> list[tuple[int, ...]]:
    """The seeds in consecutive chunks of ``size`` (all of them in one chunk for None)."""
    seeds = tuple(seeds)
    size = len(seeds) if size is None else int(size)
    return [seeds[i:i + size] for i in range(0, len(seeds), size)]


# --------------------------------------------------------------------------- shipping models


def model_files(spec: Any) -> dict[str, bytes] | None:
    """The files of a saved agent's model folder as bytes (checked by the safe format's reader); None for a baseline."""
    if spec.path is None:
        return None
    from agents.modelfile import read_model

    folder = read_model(spec.path)
    return {p.name: p.read_bytes() for p in sorted(folder.path.iterdir()) if p.is_file()}


def _unpack(files: dict[str, bytes]) -> Path:
    """A model folder on this node holding ``files`` (written once per content, by whichever worker comes first)."""
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + hashlib.sha256(files[name]).digest())
    root = Path(tempfile.gettempdir()) / "apc-bench-ray" / digest.hexdigest()[:32]
    final = root / "model"
    if (final / "model.json").is_file():
        return final
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".model.", dir=root))
    for name, data in files.items():
        if Path(name).name != name:
            raise ValueError(f"model file name {name!r} is not a plain file name")
        (staging / name).write_bytes(data)
    try:
        os.rename(staging, final)
    except OSError:  # another worker was first: its folder has the same content
        shutil.rmtree(staging, ignore_errors=True)
    return final


def _task(policy: str, files: dict[str, bytes] | None, scenario: str | Scenario,
          seeds: tuple[int, ...]) -> list[dict[str, Any]]:
    """One Ray task: the process pool's job on one seed chunk (a shipped agent unpacked on this node first)."""
    from .jobs import evaluate_job
    from .specs import PolicySpec

    spec: str | PolicySpec = policy if files is None else PolicySpec(policy, path=str(_unpack(files)))
    return evaluate_job(spec, scenario, seeds)


# --------------------------------------------------------------------------- running


def _submit(jobs: Sequence[tuple[str, str | Scenario]], seed_chunks: list[tuple[int, ...]]) -> dict[Any, tuple[int, int]]:
    """One Ray task per (job, seed chunk); ``{ObjectRef: (job index, chunk index)}``."""
    import ray

    from .specs import parse_spec

    remote = ray.remote(num_cpus=1, max_retries=0)(_task)
    shipped: dict[str, Any] = {}
    refs = {}
    for i, (policy, scenario) in enumerate(jobs):
        spec = parse_spec(policy)
        if spec.path is not None and policy not in shipped:
            shipped[policy] = ray.put(model_files(spec))
        name = spec.name if spec.path is not None else str(policy)
        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        for j, part in enumerate(seed_chunks):
            refs[remote.remote(name, shipped.get(policy), sc, part)] = (i, j)
    return refs


def _checked_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A task's rows, refused if a worker runs another apc-bench version than the driver."""
    for r in rows:
        if r["version"] != __version__:
            raise RuntimeError(f"a Ray worker runs apc-bench {r['version']}, the driver {__version__}: install the "
                               "same apc-bench on every node")
    return rows


def run_jobs(jobs: Sequence[tuple[str, str | Scenario]], seeds: Sequence[int], on_done: Callable[[list[dict[str, Any]]], None],
             *, address: str = LOCAL, num_cpus: int = 2, seeds_per_task: int | None = None) -> None:
    """Run the (policy, scenario) jobs on Ray; ``on_done(rows)`` once per job, its rows in seed order.

    The leaderboard's ``_run_jobs`` contract: on any exception (KeyboardInterrupt included)
    the tasks not finished are cancelled and the exception propagates; what ``on_done``
    received is kept.
    """
    if not jobs:
        return
    import ray

    seed_chunks = chunks(seeds, seeds_per_task)
    with cluster(address, num_cpus):
        refs = _submit(jobs, seed_chunks)
        parts: dict[int, dict[int, list[dict[str, Any]]]] = {}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1, timeout=_POLL_S)
                for ref in done:
                    i, j = refs[ref]
                    parts.setdefault(i, {})[j] = _checked_rows(ray.get(ref))
                    if len(parts[i]) == len(seed_chunks):
                        got = parts.pop(i)
                        on_done([r for k in range(len(seed_chunks)) for r in got[k]])
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise


def _result(row: dict[str, Any]) -> RunResult:
    """A :class:`RunResult` from its results JSON (no recorded arrays, no episode return)."""
    meta = {k: row[k] for k in META_KEYS}
    metrics = {k: v for k, v in row.items() if k not in ("policy", "scenario", "seed", *META_KEYS)}
    return RunResult(row["policy"], row["scenario"], row["seed"], metrics, None, meta)


def evaluate_on_ray(policy: str, scenario: Scenario, seeds: Sequence[int], *, address: str = LOCAL,
                    num_cpus: int = 2, seeds_per_task: int | None = None) -> list[RunResult]:
    """:func:`apc_env.app.specs.evaluate` on Ray: the policy's and the reference's runs as tasks, each run
    scored against the reference's anchor on all ``seeds`` (as the in-process evaluation scores it)."""
    jobs = [(policy, scenario)] + ([] if str(policy) == REFERENCE_POLICY else [(REFERENCE_POLICY, scenario)])
    rows: list[list[dict[str, Any]]] = []
    run_jobs(jobs, seeds, rows.append, address=address, num_cpus=num_cpus, seeds_per_task=seeds_per_task)
    ref = next(r for r in rows if r[0]["policy"] == REFERENCE_POLICY)
    mine = next((r for r in rows if r is not ref), ref)
    results = [_result(r) for r in mine]
    for r, row in zip(results, add_scores([dict(r) for r in mine], reference_rows=ref)):
        r.metrics = {"score": row["score"], **r.metrics}
    return results


# --------------------------------------------------------------------------- sweeps (Ray Tune)


def _final_score(run_dir: Path) -> float | None:
    """The last evaluation's mean primary score of a run folder (its ``evaluations.csv``), or None."""
    import csv

    path = run_dir / "evaluations.csv"
    if not path.is_file():
        return None
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return float(rows[-1]["score"]) if rows else None


def _trial(config: dict[str, Any], trials: Sequence[Any]) -> None:
    """A Ray Tune trial: :func:`agents.train.train` into the trial's run folder (continued if it holds a run)."""
    from ray import tune

    from agents.train import train

    trial = trials[config["trial"]]
    resume = trial.resume
    model = train(trial.algo, trial.config, trial.run_dir, total_steps=trial.total_steps, seed=trial.seed,
                  resume=resume, progress=False)
    tune.report({"score": _final_score(Path(trial.run_dir)), "resumed": resume,
                 "finished": (model / "model.json").is_file()})


def run_trials(trials: Sequence[Any], storage: Path, resume: bool) -> list[dict[str, Any]]:
    """Run every trial (:class:`apc_env.app.sweep.Trial`) as a Ray Tune trial of 1 CPU on the connected cluster.

    Returns per trial ``{"label", "seed", "run_dir", "score", "resumed", "finished"}``; a
    failed trial raises RuntimeError naming its run folder (the others' folders are kept).
    """
    from ray import tune

    trainable = tune.with_resources(tune.with_parameters(_trial, trials=list(trials)), {"cpu": 1})
    tuner = tune.Tuner(
        trainable,
        param_space={"trial": tune.grid_search(list(range(len(trials))))},
        tune_config=tune.TuneConfig(num_samples=1),
        run_config=tune.RunConfig(storage_path=str(Path(storage).resolve()), name="sweep", verbose=1,
                                  failure_config=tune.FailureConfig(max_failures=0)),
    )
    grid = tuner.fit()
    out = []
    for result in grid:
        trial = trials[result.config["trial"]]
        if result.error is not None:
            raise RuntimeError(f"sweep: the trial of {trial.run_dir} failed: {result.error}")
        m = result.metrics or {}
        out.append({"label": trial.label, "seed": trial.seed, "run_dir": trial.run_dir, "score": m.get("score"),
                    "resumed": m.get("resumed"), "finished": m.get("finished")})
    return sorted(out, key=lambda r: (r["label"], r["seed"]))
