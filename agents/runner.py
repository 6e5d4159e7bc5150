"""The run folder: config, periodic evaluation, checkpoints, exact resume, final model, timing.

A training script (:mod:`agents.ppo`, :mod:`agents.sac`, :mod:`agents.ppo_ma`) calls
``Run(...).prepare(resume)``, builds its env (:func:`normalize`) and model, calls
:func:`resume` when continuing, then :func:`learn`; this module does the bookkeeping that is
the same for every algorithm::

    out_dir/
      config.yaml            resolved config (after command-line overrides)
      model/                 the final model (agents.modelfile): what load_policy reads
      evaluations.csv        step, env_steps, wall_s, score (mean primary score over the evaluation
                             scenarios and seeds), score per scenario, gate passes, tracking, loads
      timing.json            throughput and the share of time inside the simulator
      tb/                    TensorBoard logs
      checkpoints/step_000123456/   a checkpoint (agents.checkpoint): model/, tensors, arrays, state.json

Each evaluation scores the policy with the primary score (:mod:`apc_env.scoring`: 100 is
``ccl_tcl`` on the same episode) on every ``eval_scenarios`` x ``eval_seeds`` episode.
Scenarios with the same farm layout and episode length run as one batch
(:func:`apc_env.evaluation.evaluate_together`: one policy call per control step for all of
them, the network in blocks of one scenario's seeds), which gives bitwise the numbers of
evaluating each scenario alone at about half the cost. The reference's runs are the same at every evaluation: they are computed once per run or,
when the environment variable ``APC_BENCH_REFERENCE_CACHE`` names a folder, once per
machine (one JSON of metrics per scenario hash, seed, backend and package version).

Checkpoints are written at rollout boundaries (after a PPO update, between SAC's
collection and training phases) every ``checkpoint_every`` timesteps and at the end.
Interrupting training (SIGINT / Ctrl-C or SIGTERM) writes a checkpoint at the next boundary
and stops cleanly; ``resume=True`` continues from the latest checkpoint, and the resumed run
equals an uninterrupted one bitwise: the checkpoint holds the envs mid-episode, every
wrapper's state, the optimizers, SB3's last observations and every generator.

:func:`check_run_dir` is every check of a run folder (an existing run without ``resume``, a
resume of another algorithm or config, fewer total steps than already trained, a broken
checkpoint); ``apc-bench train`` calls it before any work through
:func:`agents.train.check_run`, and :meth:`Run.prepare` again.
"""

from __future__ import annotations

import csv
import functools
import json
import shutil
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from apc_env.metrics import TRAINING_METRICS

from . import checkpoint as ckpt_format
from .config import read_run_config, save_config, to_dict
from .modelfile import MODEL_DIR, save_model
from .normalization import ObsNormalizer
from .wrappers import StepTimer

SUMMARY_METRICS = TRAINING_METRICS
"""The metrics of evaluations.csv, from the registry (:data:`apc_env.metrics.TRAINING_METRICS`)."""
EVAL_COLUMNS = ("step", "env_steps", "wall_s", "score", "gate_pass_fraction", *SUMMARY_METRICS)
"""Columns of evaluations.csv, then ``score:<scenario>`` for each evaluation scenario: means over the
evaluation scenarios and seeds (``gate_pass_fraction``: the share of episodes inside the tracking gate)."""


def eval_columns(args: Any) -> list[str]:
    """The columns of a run's evaluations.csv."""
    return [*EVAL_COLUMNS, *(f"score:{name}" for name in args.eval_scenarios)]


def reference_metrics(scenario: Any, seeds: list[int], meta: dict[str, Any],
                      memo: dict[tuple, list[dict[str, Any]]] | None = None) -> list[dict[str, Any]]:
    """The score reference's (``ccl_tcl``) metrics on ``scenario`` and ``seeds`` (see the module docstring);
    ``meta`` is the provenance of the runs they are compared with (:func:`apc_env.evaluation.run_meta`);
    ``memo`` (a run's own dict) keeps them for the run's next evaluations."""
    import os

    from apc_env.evaluation import evaluate
    from apc_env.scoring import REFERENCE_POLICY
    from baselines import make_baseline

    def factory(layout):
        return make_baseline(REFERENCE_POLICY, layout)

    factory.__name__ = REFERENCE_POLICY
    folder = os.environ.get("APC_BENCH_REFERENCE_CACHE")
    if not folder:
        ident = (meta["scenario_hash"], meta["backend"], tuple(seeds))
        if memo is None or ident not in memo:
            runs = [r.metrics for r in evaluate(factory, scenario, seeds)]
            if memo is None:
                return runs
            memo[ident] = runs
        return memo[ident]
    key = "_".join(str(meta[k]) for k in ("scenario_hash", "version", "score_version", "backend", "numba_version"))
    out, missing = {}, []
    for seed in seeds:
        path = Path(folder) / f"{scenario.name}_{key}_{seed}.json"
        if path.is_file():
            out[seed] = json.loads(path.read_text())
        else:
            missing.append(seed)
    if missing:
        Path(folder).mkdir(parents=True, exist_ok=True)
        for seed, r in zip(missing, evaluate(factory, scenario, missing)):
            out[seed] = r.metrics
            path = Path(folder) / f"{scenario.name}_{key}_{seed}.json"
            tmp = path.with_suffix(f".tmp{os.getpid()}")
            tmp.write_text(json.dumps(r.metrics))
            tmp.rename(path)
    return [out[s] for s in seeds]


def _blocked_policy(build: Callable[[Any, Any], Any], scenario: Any, n_seeds: int, layout: Any) -> Any:
    """The evaluation policy ``build(layout, scenario)``, its network acting on one scenario's batch of ``n_seeds``
    farms at a time (``block_farms``: the batch sizes, hence the actions, of evaluating each scenario alone)."""
    policy = build(layout, scenario)
    if hasattr(policy, "block_farms"):
        policy.block_farms = n_seeds
    return policy


def batch_groups(keys: list[Any], scenarios: list[Any]) -> list[list[Any]]:
    """``keys`` of the scenarios that can be evaluated as one batch (the same farm layout and episode
    length), grouped in first-seen order."""
    from apc_env.evaluation import batch_key

    groups: dict[tuple, list[Any]] = {}
    for key, sc in zip(keys, scenarios):
        groups.setdefault(batch_key(sc), []).append(key)
    return list(groups.values())


def check_run_dir(algo: str, args: Any, out_dir: str | Path, resume: bool) -> ckpt_format.Checkpoint | None:
    """Check a run folder before training; the (read, checked) checkpoint to resume from, or None.

    ValueError (one line, naming the folder and what to do) for: a file where the folder
    should be; a folder that holds a run, without ``resume``; with ``resume``, a folder without
    a run, a run of another algorithm, a config that differs in anything but
    ``total_timesteps``, fewer total timesteps than the checkpoint has trained; and a
    :class:`~agents.safefiles.ModelFileError` for a checkpoint file it refuses.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: an existing file, not a run folder")
    holds_run = out.is_dir() and any((out / name).exists() for name in ("config.yaml", "checkpoints", MODEL_DIR))
    if not resume:
        if holds_run:
            raise ValueError(f"{out} already holds a run: add --resume to continue it, or give another --out")
        return None
    if not (out / "config.yaml").is_file():
        raise ValueError(f"--resume: {out} holds no run to resume (no config.yaml): drop --resume to start one there")
    old_algo, old = read_run_config(out)
    if old_algo != algo:
        raise ValueError(f"--resume: {out} is a {old_algo} run, not {algo}: resume it with --algo {old_algo}")
    new = to_dict(args)
    for key, value in to_dict(old).items():
        if key != "total_timesteps" and new[key] != value:
            raise ValueError(f"--resume: {key} is {value!r} in {out / 'config.yaml'} but {new[key]!r} now; "
                             "only total_timesteps (--total-steps) may change when resuming")
    complete = sorted(p for p in (out / "checkpoints").glob("step_*") if ckpt_format.is_complete(p))
    if not complete:
        return None
    latest = ckpt_format.read(complete[-1], args)  # checked whole, against this config, before any work
    if latest.state["algo"] != algo:
        raise ValueError(f"--resume: {latest.path} was written by another config than {out / 'config.yaml'}")
    if args.total_timesteps < latest.step:
        raise ValueError(f"--total-steps {args.total_timesteps} is below the {latest.step} steps {out} has already "
                         f"trained: give at least {latest.step}")
    return latest


# ---------------------------------------------------------------------------- the run

class Run:
    """One run directory (see the module docstring)."""

    def __init__(self, algo: str, args: Any, out_dir: str | Path, n_agents_per_farm: int = 1) -> None:
        self.algo = algo
        self.args = args
        self.dir = Path(out_dir)
        self.ckpt_dir = self.dir / "checkpoints"
        self.agents_per_farm = n_agents_per_farm
        self.wall_offset = 0.0
        self.session_start = time.perf_counter()
        self.session_step0 = 0
        self.eval_seconds = 0.0
        self.ckpt_seconds = 0.0
        self.reference_runs: dict[tuple, list[dict[str, Any]]] = {}  # the reference's metrics, once per run
        self.resumed_from: Path | None = None
        self.tb_dir = str(self.dir / "tb")
        self.stop_requested = False

    # ------------------------------------------------------------ directory state
    def checkpoints(self) -> list[Path]:
        """Complete checkpoints, oldest first."""
        if not self.ckpt_dir.is_dir():
            return []
        return sorted(p for p in self.ckpt_dir.glob("step_*") if ckpt_format.is_complete(p))

    def prepare(self, resume: bool) -> ckpt_format.Checkpoint | None:
        """Check the folder (:func:`check_run_dir`), write config.yaml; the checkpoint to resume from (or None)."""
        latest = check_run_dir(self.algo, self.args, self.dir, resume)
        self.dir.mkdir(parents=True, exist_ok=True)
        save_config(self.dir / "config.yaml", self.algo, self.args)
        if latest is not None:
            state = latest.state
            self.wall_offset = float(state["wall_s"])
            self.resumed_from = latest.path
            self._truncate_evaluations(latest.step)
        elif resume:
            print(f"resume: {self.dir} has no checkpoint yet: training it from step 0")
            self._truncate_evaluations(-1)
        return latest

    def _truncate_evaluations(self, step: int) -> None:
        """Keep the evaluations up to ``step`` (the checkpoint's); none for a negative step."""
        path = self.dir / "evaluations.csv"
        if not path.exists():
            return
        if step < 0:
            path.unlink()
            return
        with path.open() as f:
            rows = [r for r in csv.DictReader(f) if int(r["step"]) <= step]
        with path.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=eval_columns(self.args))
            w.writeheader()
            w.writerows(rows)

    # ------------------------------------------------------------ time
    def wall_s(self) -> float:
        return self.wall_offset + time.perf_counter() - self.session_start

    # ------------------------------------------------------------ checkpoints
    def save_checkpoint(self, model: Any, writer: Callable[..., None] | None = None) -> Path:
        """A checkpoint of ``model`` at its step (:mod:`agents.checkpoint`), written whole or not at all.

        ``writer(folder, algo, args, info)`` writes it for a trainer that is not an SB3 model
        (default: :func:`agents.checkpoint.save`)."""
        t0 = time.perf_counter()
        step = int(model.num_timesteps)
        final = self.ckpt_dir / f"step_{step:09d}"
        tmp = self.ckpt_dir / f".tmp_step_{step:09d}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        info = {"step": step, "seed": self.args.seed, "wall_s": self.wall_s(),
                "resumed_from": None if self.resumed_from is None else self.resumed_from.name}
        if writer is None:
            ckpt_format.save(tmp, model, self.algo, self.args, info)  # state.json last: marks it complete
        else:
            writer(tmp, self.algo, self.args, info)
        shutil.rmtree(final, ignore_errors=True)
        tmp.rename(final)
        for old in self.checkpoints()[: -self.args.keep_checkpoints]:
            shutil.rmtree(old, ignore_errors=True)
        self.ckpt_seconds += time.perf_counter() - t0
        return final

    # ------------------------------------------------------------ evaluation
    def evaluation_scenarios(self) -> list[Any]:
        from apc_env.scenario import load_scenario

        return [load_scenario(name, **self.args.eval_overrides) for name in self.args.eval_scenarios]

    def score_runs(self, policy_factory: Callable[[Any], Any], scenarios: list[Any]) -> list[list[Any]]:
        """``evaluate`` on evaluation scenarios that share a farm layout and the eval seeds (one batch:
        :func:`apc_env.evaluation.evaluate_together`), each run scored against ``ccl_tcl``; one list per scenario."""
        from apc_env.evaluation import evaluate_together
        from apc_env.scoring import score

        seeds = list(self.args.eval_seeds)
        together = evaluate_together(policy_factory, scenarios, seeds, env_kwargs=self.args.interface_kwargs())
        for scenario, results in zip(scenarios, together):
            refs = reference_metrics(scenario, seeds, results[0].meta, self.reference_runs)
            for r, ref in zip(results, refs):
                r.metrics = {"score": score(r.metrics, ref), **r.metrics}
        return together

    def evaluate(self, model: Any, policy_builder: Callable[..., Any]) -> dict[str, float]:
        """Evaluate an SB3 model at its step (:meth:`evaluate_at`), with its VecNormalize's statistics now."""
        vn = model.get_vec_normalize_env()
        normalizer = ObsNormalizer.from_vecnormalize(vn) if vn is not None else None
        return self.evaluate_at(int(model.num_timesteps),
                                lambda layout, sc: policy_builder(model, layout, normalizer, sc))

    def evaluate_at(self, step: int, build: Callable[[Any, Any], Any]) -> dict[str, float]:
        """One row of evaluations.csv at ``step``, appended and returned: ``build(layout, scenario)`` is the
        policy on each evaluation scenario (a trainer without an SB3 model, :mod:`agents.rllib_ppo_ma`, calls
        this directly).

        Scenarios with the same farm layout and episode length run as one batch (the policy is
        built with the first of them), which gives the runs of separate evaluations bitwise."""
        from apc_env.scoring import passes_gate

        t0 = time.perf_counter()
        row: dict[str, Any] = {"step": int(step), "env_steps": int(step) // self.agents_per_farm,
                               "wall_s": round(self.wall_s(), 2)}
        scenarios = self.evaluation_scenarios()
        runs: dict[int, list[Any]] = {}
        for group in batch_groups(list(range(len(scenarios))), scenarios):
            first = scenarios[group[0]]
            factory = functools.partial(_blocked_policy, build, first, len(self.args.eval_seeds))
            runs.update(zip(group, self.score_runs(factory, [scenarios[i] for i in group])))
        every = []
        for i, scenario in enumerate(scenarios):
            row[f"score:{scenario.name}"] = float(np.mean([r.metrics["score"] for r in runs[i]]))
            every.extend(runs[i])
        row["score"] = float(np.mean([r.metrics["score"] for r in every]))
        row["gate_pass_fraction"] = float(np.mean([passes_gate(r.metrics) for r in every]))
        for key in SUMMARY_METRICS:
            row[key] = float(np.mean([r.metrics[key] for r in every]))
        path = self.dir / "evaluations.csv"
        new = not path.exists()
        with path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=eval_columns(self.args))
            if new:
                w.writeheader()
            w.writerow(row)
        self.eval_seconds += time.perf_counter() - t0
        return row

    # ------------------------------------------------------------ timing
    def timing(self, model: Any, timer: StepTimer) -> dict[str, float]:
        wall = time.perf_counter() - self.session_start
        steps = int(model.num_timesteps) - self.session_step0
        train_wall = max(wall - self.eval_seconds - self.ckpt_seconds, 1e-9)
        return {
            "session_wall_s": wall,
            "timesteps": steps,
            "env_steps": steps // self.agents_per_farm,
            "timesteps_per_s": steps / train_wall,
            "env_steps_per_s": steps / self.agents_per_farm / train_wall,
            "sim_seconds": timer.seconds,
            "sim_share": timer.seconds / train_wall,
            "eval_seconds": self.eval_seconds,
            "checkpoint_seconds": self.ckpt_seconds,
            "note": "rates exclude evaluation and checkpoint time; sim_share = time inside the env's reset/step "
                    "(simulator + adapters) / training wall time",
        }


class RunCallback(BaseCallback):
    """Periodic evaluation and checkpoints at rollout boundaries; a clean stop on request."""

    def __init__(self, run: Run, policy_builder, timer: StepTimer) -> None:
        super().__init__()
        self.run = run
        self.policy_builder = policy_builder
        self.timer = timer
        self.last_eval = -1
        self.last_ckpt = -1
        self.stopped = False

    def _init_callback(self) -> None:
        n = self.model.num_timesteps
        self.run.session_step0 = n
        self.last_ckpt = n
        every = self.run.args.eval_every
        self.next_eval = n if not (self.run.dir / "evaluations.csv").exists() else (n // every + 1) * every
        self.next_ckpt = (n // self.run.args.checkpoint_every + 1) * self.run.args.checkpoint_every

    def _evaluate(self) -> None:
        row = self.run.evaluate(self.model, self.policy_builder)
        self.last_eval = row["step"]
        for key in ("score", "gate_pass_fraction", "tracking_mae_pct", "thrust_spread_kn"):
            self.logger.record(f"eval/{key}", row[key])
        t = self.run.timing(self.model, self.timer)
        self.logger.record("time/env_steps_per_s", t["env_steps_per_s"])
        self.logger.record("time/sim_share", t["sim_share"])

    def _on_rollout_start(self) -> None:
        n = self.model.num_timesteps
        if n >= self.next_eval:
            self._evaluate()
            self.next_eval = (n // self.run.args.eval_every + 1) * self.run.args.eval_every
        if n >= self.next_ckpt or self.run.stop_requested:
            if n != self.last_ckpt:
                self.run.save_checkpoint(self.model)
                self.last_ckpt = n
            self.next_ckpt = (n // self.run.args.checkpoint_every + 1) * self.run.args.checkpoint_every
            self.stopped = self.run.stop_requested

    def _on_step(self) -> bool:
        return not self.stopped


class ProgressBar(BaseCallback):
    """A tqdm bar over timesteps (SB3's own needs rich, which is not a dependency)."""

    def __init__(self, total: int) -> None:
        super().__init__()
        self.total = total
        self.bar = None

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=self.total, initial=self.model.num_timesteps, unit="step", dynamic_ncols=True,
                        desc="train", smoothing=0.05)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


# ---------------------------------------------------------------------------- the steps of a script

def normalize(run: Run, venv: VecEnv) -> VecEnv:
    """``venv`` under a fresh VecNormalize, if the run normalises (a checkpoint restores its statistics)."""
    args = run.args
    if not (args.norm_obs or args.norm_reward):
        return venv
    return VecNormalize(venv, norm_obs=args.norm_obs, norm_reward=args.norm_reward, clip_obs=args.clip_obs,
                        gamma=args.gamma)


def resume(run: Run, model: Any, checkpoint: ckpt_format.Checkpoint) -> Any:
    """Continue ``model`` (built afresh from the run's config, on the run's env) from a checkpoint."""
    ckpt_format.restore(checkpoint, model)
    print(f"resuming {run.dir} from {checkpoint.path.name} (step {model.num_timesteps})")
    return model


def save_final(run: Run, model: Any) -> Path:
    """The run's final model folder."""
    return save_model(run.dir / MODEL_DIR, run.algo, run.args, model.policy, model.observation_space.shape,
                      model.action_space.shape, model.get_vec_normalize_env(), int(model.num_timesteps))


def learn(
    run: Run,
    model: Any,
    timer: StepTimer,
    policy_builder: Callable[..., Any],
    *,
    log_interval: int = 1,
    progress: bool = True,
    callbacks: list[BaseCallback] | None = None,
) -> Path:
    """Train up to ``args.total_timesteps`` with evaluations and checkpoints; save the final model.

    ``policy_builder(model, layout, normalizer, scenario)`` makes the evaluation policy;
    ``log_interval`` is SB3's (rollouts for on-policy, episodes for off-policy algorithms).
    Returns the path of the final model folder (not written if training was stopped by a
    signal: a checkpoint was, and ``resume=True`` continues).
    """
    args = run.args
    main_cb = RunCallback(run, policy_builder, timer)
    cb: list[BaseCallback] = [main_cb]
    if progress:
        cb.append(ProgressBar(args.total_timesteps))
    cb.extend(callbacks or [])
    remaining = args.total_timesteps - model.num_timesteps
    previous = {}

    def request_stop(signum, frame):
        if run.stop_requested:  # a second signal: stop now
            raise KeyboardInterrupt
        run.stop_requested = True
        print(f"\n{signal.Signals(signum).name}: writing a checkpoint at the next rollout boundary, then stopping "
              "(again to abort now)")

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, request_stop)
        except ValueError:  # not the main thread: no clean-stop handler
            pass
    run.session_start = time.perf_counter()
    try:
        if remaining > 0:
            model.learn(remaining, callback=CallbackList(cb), reset_num_timesteps=False,
                        tb_log_name=run.algo.replace("-", "_"), log_interval=log_interval)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    env = model.get_env()
    final = run.dir / MODEL_DIR
    if main_cb.stopped:
        print(f"stopped: checkpoint at step {main_cb.last_ckpt}; continue with resume=True (--resume)")
        (run.dir / "timing.json").write_text(json.dumps(run.timing(model, timer), indent=1) + "\n")
        env.close()
        return final
    if remaining <= 0:
        print(f"{run.dir}: already trained to step {model.num_timesteps} (total_timesteps {args.total_timesteps})")
    else:
        if main_cb.last_eval != model.num_timesteps:
            main_cb._evaluate()
            model.logger.dump(model.num_timesteps)
        if main_cb.last_ckpt != model.num_timesteps:
            run.save_checkpoint(model)
    save_final(run, model)
    if remaining > 0:
        (run.dir / "timing.json").write_text(json.dumps(run.timing(model, timer), indent=1) + "\n")
    env.close()
    return final
