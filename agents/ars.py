"""Augmented random search (ARS V2-t, Mania et al. 2018) of one network shared by every turbine.

Random search on whole-episode returns instead of a policy gradient. Each iteration draws
``n_directions`` random directions d of the network's parameters theta and runs the two
policies theta + nu d and theta - nu d on the same episodes (the same seeds: common random
numbers), then moves theta along the ``top_directions`` best directions::

    theta += alpha / (b * sigma_R) * sum_k (R(theta + nu d_k) - R(theta - nu d_k)) d_k

with sigma_R the standard deviation of the 2 b returns used (Mania et al., Algorithm 2, V2-t).
The observations are normalised by the running mean and variance of every state visited
(V2), frozen within an iteration and updated after it.

One departure from the paper: the return of a policy is its mean over the iteration's
episodes of each episode's return *standardised over the 2 n_directions policies run on
that episode*. The training scenarios' episodes differ in difficulty by two orders of
magnitude (an episode whose demand the wind cannot meet earns a large tracking penalty
whatever the policy does), and the raw mean would rank directions by those episodes alone;
standardised per episode, each episode counts once, as each episode counts once in the
primary score.

Why random search here: the residual a policy adds to ``teq_ccl_ff`` moves the loads
by tenths of a percent over a whole episode, a signal that PPO's per-step advantages did
not resolve in 21 runs (``models/README.md``); a search over whole-episode returns sees it
directly, and all ``2 n_directions`` policies step together on the batched core (one vector
env per training scenario).

The network acts per turbine on its local features (as :mod:`agents.ppo_ma`; any layout):
a tanh MLP of ``net_arch`` (``[]``: linear), its output layer zero at the start, so the first
policy is the baseline of the residual action mode. Timesteps count farm steps: an iteration
runs ``2 n_directions`` x ``num_envs`` episodes (``num_envs`` split over the scenarios), and a
run trains whole iterations up to ``total_timesteps`` (at least one).
Checkpoints (every ``checkpoint_every`` steps, at iteration ends) hold the parameters, the
statistics and the generators: a resumed run equals an uninterrupted one bitwise.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from .common import EVAL_SEED_MIN, BaseArgs, mlp_parameters
from .normalization import NORM_EPSILON, ObsNormalizer, merge_moments, observation_stats
from .ppo_ma import eval_policy, make_policy  # the shared network acts for each turbine as ppo-ma's does

FINAL_MODELS = ("last", "best_validation")
"""What a run's model/ holds at the end (Args.final_model)."""
STEP_SCHEDULES = ("constant", "linear")
"""How the step alpha changes over a run (Args.step_schedule)."""
BEST_DIR = "best_model"
"""The model folder of the best evaluation so far in a run folder (final_model: best_validation)."""

__all__ = ["Args", "SharedNetwork", "Trainer", "build_network", "eval_policy", "iteration_draws", "main",
           "make_policy", "parameter_count"]
"""The script protocol of agents.algos."""

@dataclass
class Args(BaseArgs):
    """ars hyperparameters (configs/agents/ars.yaml), on top of :class:`BaseArgs`."""

    n_directions: int
    """random directions per iteration (the paper's N); each runs as theta + nu d and theta - nu d"""
    top_directions: int
    """the best directions the update uses (the paper's b), by max(R+, R-)"""
    step_size: float
    """the update's step (the paper's alpha)"""
    noise_std: float
    """the exploration noise (the paper's nu): the perturbation's scale in parameter units (the network
    acts on normalised features, so one scale fits every input)"""
    use_positions: bool
    """give each turbine its (row, column) position features (as ppo-ma); false zeroes them"""
    final_model: str
    """last | best_validation: the network the run's model/ holds at the end, the last iteration's, or the one of
    the periodic evaluation with the highest validation score (the earliest of equal ones; kept in best_model/
    as it is found): random search steps as far near an optimum as away from it, so its validation score drifts
    after its peak, and the selection uses the validation scenarios only"""
    step_schedule: str = "constant"
    """constant | linear: the step of iteration k (k = 0 .. K - 1, K the run's iterations, total_timesteps over the
    farm steps of one iteration) is step_size, or step_size (1 - k / K), decaying to step_size / K at the last (as
    SB3's linear schedules on the progress remaining): the search settles where it is instead of stepping as far
    near its best as away from it; optional in a file (constant, the earlier configs')"""

    def validate(self) -> None:
        super().validate()
        if self.frame_stack != 1:
            raise ValueError(f"frame_stack: ars acts on the current observation only, set 1 (got {self.frame_stack})")
        if self.norm_reward:
            raise ValueError("norm_reward: ars standardises each episode's returns itself: set false")
        if not 1 <= self.top_directions <= self.n_directions:
            raise ValueError(f"top_directions: must be in 1..n_directions = {self.n_directions}, "
                             f"got {self.top_directions}")
        for key in ("step_size", "noise_std"):
            if getattr(self, key) <= 0:
                raise ValueError(f"{key}: must be > 0, got {getattr(self, key)}")
        if self.step_schedule not in STEP_SCHEDULES:
            raise ValueError(f"step_schedule: expected one of {', '.join(STEP_SCHEDULES)}, got {self.step_schedule!r}")
        if self.final_model not in FINAL_MODELS:
            raise ValueError(f"final_model: expected one of {', '.join(FINAL_MODELS)}, got {self.final_model!r}")

    def steps_per_iteration(self) -> int:
        """Farm steps of one iteration: 2 n_directions policies x the episodes of every scenario."""
        from apc_env.scenario import load_scenario

        per = self.num_envs // len(self.scenarios())
        return 2 * self.n_directions * per * sum(load_scenario(s, **self.scenario_overrides).n_steps
                                                 for s in self.scenarios())


# ---------------------------------------------------------------------------- the network

class SharedNetwork(nn.Module):
    """A tanh MLP from one turbine's (normalised) features to its output in [-1, 1].

    ``forward_many(x, theta)`` runs P parameter vectors at once on their own rows
    (``x`` (P, R, d), ``theta`` (P, n_params)): the perturbed policies of an iteration in
    one batched product per layer. ``predict`` is the benchmark's interface
    (:class:`agents.policies.SharedAgentPolicy` calls it): the network's own parameters on
    rows (R, d), clipped to [-1, 1]. Both are the same arithmetic (``forward`` is
    ``forward_many`` with P = 1).
    """

    def __init__(self, observation_space: Any, net_arch: list[int]) -> None:
        super().__init__()
        self.observation_space = observation_space
        self.action_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        sizes = [int(np.prod(observation_space.shape)), *net_arch, 1]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        with torch.no_grad():  # the first policy is the baseline: zero output
            self.layers[-1].weight.zero_()
            self.layers[-1].bias.zero_()

    @property
    def n_params(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def flat(self) -> torch.Tensor:
        """The parameters as one vector (layer by layer, weight then bias)."""
        return torch.cat([p.detach().reshape(-1) for p in self.parameters()])

    def set_flat(self, theta: torch.Tensor) -> None:
        with torch.no_grad():
            i = 0
            for p in self.parameters():
                p.copy_(theta[i : i + p.numel()].reshape(p.shape))
                i += p.numel()

    def forward_many(self, x: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """(P, R) outputs of P parameter vectors ``theta`` (P, n_params) on their rows ``x`` (P, R, d)."""
        return self._apply_layers(x, self._layer_views(theta))

    def _layer_views(self, theta: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Each layer's (bias (P, 1, out), weight transposed (P, in, out)) as views of ``theta`` (P, n_params)."""
        views, i = [], 0
        for layer in self.layers:
            n_out, n_in = layer.weight.shape
            w = theta[:, i : i + n_out * n_in].reshape(-1, n_out, n_in)
            i += n_out * n_in
            b = theta[:, i : i + n_out]
            i += n_out
            views.append((b[:, None, :], w.transpose(1, 2)))
        return views

    def _apply_layers(self, x: torch.Tensor, views: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
        for k, (b, w_t) in enumerate(views):
            x = torch.baddbmm(b, x, w_t)
            if k < len(views) - 1:
                x = torch.tanh(x)
        return x[..., 0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """:meth:`forward_many` with the network's own parameters, bitwise. Their layer views are built again only
        when a parameter changed (its storage or torch's in-place version counter, which ``set_flat`` and
        ``load_state_dict`` move): an evaluation calls this at every control step."""
        key = tuple((p.data_ptr(), p._version) for layer in self.layers for p in (layer.weight, layer.bias))
        cached = getattr(self, "_own_views", None)
        if cached is None or cached[0] != key:
            cached = (key, self._layer_views(self.flat()[None]))
            self._own_views = cached
        return self._apply_layers(x[None], cached[1])[0]

    def set_training_mode(self, mode: bool) -> None:
        self.train(mode)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        x = torch.as_tensor(np.asarray(observation, dtype=np.float32))
        with torch.no_grad():
            out = self.forward(x).numpy()
        return np.clip(out, -1.0, 1.0)[:, None], None


def build_network(args: Args, observation_space, action_space, acting: bool = False) -> SharedNetwork:
    """The shared network as the config describes it (its hidden layers drawn from torch's generator; it has no
    optimizer, ``acting`` or not)."""
    return SharedNetwork(observation_space, args.net_arch)


def parameter_count(args: Args, observation_shape: tuple[int, ...], action_shape: tuple[int, ...]) -> int:
    """The parameters of :func:`build_network`'s network, from the config and the spaces alone."""
    return mlp_parameters([int(np.prod(observation_shape)), *args.net_arch, 1])


# ---------------------------------------------------------------------------- training

class RunningStats:
    """Mean and variance of every feature row seen (Chan's parallel update; SB3's count starts at 1e-4)."""

    def __init__(self, size: int) -> None:
        self.mean, self.var, self.count = np.zeros(size), np.ones(size), 1e-4
        self._sum, self._sumsq, self._n = np.zeros(size), np.zeros(size), 0

    def accumulate(self, x: np.ndarray) -> None:
        """Add rows (R, d) to the pending batch (merged by :meth:`merge`)."""
        x = np.asarray(x, np.float64)
        self._sum += x.sum(axis=0)
        self._sumsq += np.square(x).sum(axis=0)
        self._n += len(x)

    def merge(self) -> None:
        """Fold the pending rows into the statistics."""
        if self._n == 0:
            return
        n = self._n
        mean = self._sum / n
        var = np.maximum(self._sumsq / n - mean**2, 0.0)
        self.mean, self.var, self.count = merge_moments(self.mean, self.var, self.count, mean, var, n)
        self._sum[:], self._sumsq[:], self._n = 0.0, 0.0, 0

    def arrays(self, args: Args) -> dict[str, np.ndarray]:
        """As the arrays of a ``vecnormalize.npz`` (no reward statistics: returns are standardised per episode)."""
        return observation_stats(self.mean, self.var, self.count, args.clip_obs, gamma=1.0)

    def normalizer(self, args: Args):
        if not args.norm_obs:
            return None
        return ObsNormalizer(self.mean, self.var, args.clip_obs, NORM_EPSILON)


def iteration_draws(rng: np.random.Generator, n_directions: int, n_params: int, per: int,
                    n_scenarios: int) -> tuple[torch.Tensor, list[np.ndarray]]:
    """An iteration's draws from the run's generator, in the order they are made: the directions (n_directions,
    n_params), float64, then the ``per`` episode seeds of each training scenario (the same for every policy)."""
    directions = torch.as_tensor(rng.standard_normal((n_directions, n_params)))
    return directions, [rng.integers(0, EVAL_SEED_MIN, per) for _ in range(n_scenarios)]


class Trainer:
    """The search's state and its iteration: one vector env per training scenario, the network, the
    statistics, the generator of directions and episode seeds (``seed`` of the config)."""

    def __init__(self, args: Args) -> None:
        from gymnasium.vector import AutoresetMode

        from apc_env.envs.vector_env import WakedFarmVectorEnv

        from .features import local_feature_size
        from .multiagent import turbine_positions
        from .wrappers import SPREAD_INFO_KEY, Dispatch

        self.args = args
        self.per = args.num_envs // len(args.scenarios())
        self.n_policies = 2 * args.n_directions
        farms = self.n_policies * self.per
        keys = (SPREAD_INFO_KEY,) if args.reward_transform == "teq_spread" else ()
        self.venvs = [WakedFarmVectorEnv(farms, autoreset_mode=AutoresetMode.DISABLED, info_keys=keys,
                                         **args.env_kwargs(name)) for name in args.scenarios()]
        self.layouts = [v.obs_layout for v in self.venvs]
        self.dispatch = [Dispatch(args.action_mode, lay, args.residual_scale) for lay in self.layouts]
        self.positions = [turbine_positions(v.base_scenario) if args.use_positions else None for v in self.venvs]
        sizes = {local_feature_size(lay, args.obs_features) for lay in self.layouts}
        if len(sizes) != 1:
            raise ValueError("scenario: the training scenarios of ars must have the same env version")
        size = sizes.pop()
        self.observation_space = spaces.Box(-np.inf, np.inf, (size,), dtype=np.float32)
        self.network = SharedNetwork(self.observation_space, args.net_arch)
        self.stats = RunningStats(size)
        self.rng = np.random.default_rng(args.seed)
        self.run_iterations = max(1, args.total_timesteps // args.steps_per_iteration())
        self.num_timesteps = 0
        self.iterations = 0

    # ------------------------------------------------------------------ one iteration
    def _episodes(self, part: int, theta: torch.Tensor, seeds: np.ndarray) -> np.ndarray:
        """(P, per) returns of the P parameter vectors ``theta`` on the episodes ``seeds`` of scenario ``part``
        (farm j runs policy j // per on seed j % per); the visited features go into the pending statistics."""
        from .multiagent import local_features

        args, venv, layout = self.args, self.venvs[part], self.layouts[part]
        normalizer = self.stats.normalizer(args)
        p, n = self.n_policies, layout.n_turbines
        obs, _ = venv.reset(seed=[int(s) for _ in range(p) for s in seeds])
        state, start = None, np.ones(p * self.per, bool)
        returns = np.zeros(p * self.per)
        for _ in range(venv.base_scenario.n_steps):
            x = local_features(obs, layout, args.obs_features, self.positions[part]).reshape(-1, self.stats.mean.size)
            self.stats.accumulate(x)
            z = x if normalizer is None else normalizer(x)
            with torch.no_grad():
                out = self.network.forward_many(torch.as_tensor(z).reshape(p, self.per * n, -1), theta)
            out = np.clip(out.numpy().reshape(p * self.per, n), -1.0, 1.0)
            action, state = self.dispatch[part].act(obs, state, start, out)
            start[:] = False
            obs, reward, _, _, info = venv.step(action)
            returns += self._shaped(reward, info)
        self.num_timesteps += p * self.per * venv.base_scenario.n_steps
        return returns.reshape(p, self.per)

    def _shaped(self, reward: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The reward the search maximises: the env's, or its ``reward_transform`` (as the other trainers')."""
        from .wrappers import SPREAD_INFO_KEY, robust_reward, spread_reweighted

        if self.args.reward_transform == "robust":
            return robust_reward(reward, self.args.reward_scale_pct)
        if self.args.reward_transform == "teq_spread":
            return spread_reweighted(reward, info[SPREAD_INFO_KEY])
        return np.asarray(reward, dtype=np.float64)

    def iterate(self) -> dict[str, float]:
        """One ARS V2-t iteration; its summary (the mean raw return of the 2 N policies, the update's norm)."""
        args = self.args
        theta = self.network.flat().double()
        directions, episode_seeds = iteration_draws(self.rng, args.n_directions, theta.numel(), self.per,
                                                    len(self.venvs))
        both = torch.cat([theta + args.noise_std * directions, theta - args.noise_std * directions]).float()
        standardised, raw = [], []
        for part, seeds in enumerate(episode_seeds):
            r = self._episodes(part, both, seeds)
            raw.append(r.mean())
            standardised.append((r - r.mean(axis=0)) / (r.std(axis=0) + 1e-12))
        score = np.concatenate(standardised, axis=1).mean(axis=1)
        plus, minus = score[: args.n_directions], score[args.n_directions :]
        top = np.argsort(-np.maximum(plus, minus), kind="stable")[: args.top_directions]
        sigma = np.concatenate([plus[top], minus[top]]).std() + 1e-12
        step = self.step_size() / (args.top_directions * sigma) * ((plus[top] - minus[top])[:, None]
                                                                 * directions[top].numpy()).sum(axis=0)
        self.network.set_flat(torch.as_tensor(theta.numpy() + step, dtype=torch.float32))
        self.stats.merge()
        self.iterations += 1
        return {"return_mean": float(np.mean(raw)), "step_norm": float(np.linalg.norm(step))}

    def step_size(self) -> float:
        """The step alpha of the next iteration (:attr:`Args.step_schedule`)."""
        if self.args.step_schedule == "constant":
            return self.args.step_size
        return self.args.step_size * max(1.0 - self.iterations / self.run_iterations, 1.0 / self.run_iterations)

    def normalizer(self):
        return self.stats.normalizer(self.args)

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict[str, Any]:
        """What a resume needs besides the network: the statistics, the counters and the generator."""
        s = self.stats
        return {"mean": s.mean.copy(), "var": s.var.copy(), "count": float(s.count), "iterations": self.iterations,
                "num_timesteps": self.num_timesteps, "rng": self.rng}

    def load_state(self, saved: dict[str, Any]) -> None:
        """Set :meth:`state`'s values back; ValueError unless they fit (statistics of the features' size,
        finite, variances and counts non-negative; counters non-negative integers)."""
        size = self.stats.mean.shape
        for key in ("mean", "var"):
            value = saved[key]
            if not isinstance(value, np.ndarray) or value.shape != size or value.dtype != np.float64:
                raise ValueError(f"model.{key}: expected float64 statistics of shape {size}")
            if not np.isfinite(value).all() or (key == "var" and (value < 0).any()):
                raise ValueError(f"model.{key}: non-finite values or a negative variance")
        count = saved["count"]
        if isinstance(count, bool) or not isinstance(count, (int, float)) or not 0 <= count < float("inf"):
            raise ValueError("model.count: expected a non-negative number")
        for key in ("iterations", "num_timesteps"):
            if type(saved[key]) is not int or saved[key] < 0:
                raise ValueError(f"model.{key}: expected a non-negative integer")
        self.stats.mean, self.stats.var = saved["mean"].copy(), saved["var"].copy()
        self.stats.count = float(count)
        self.iterations, self.num_timesteps = saved["iterations"], saved["num_timesteps"]

    def save_model(self, path: Path, algo: str = "ars") -> Path:
        from .modelfile import save_model

        return save_model(path, algo, self.args, self.network, self.observation_space.shape, (1,),
                          vecnormalize=self.stats.arrays(self.args) if self.args.norm_obs else None,
                          num_timesteps=self.num_timesteps)

    def save_checkpoint(self, path: Path, algo: str, args: Any, info: dict[str, Any]) -> None:
        """A checkpoint in :mod:`agents.checkpoint`'s format (written by :func:`agents.checkpoint.save_plain`)."""
        from . import checkpoint as ckpt_format

        self.save_model(path / ckpt_format.MODEL_DIR, algo)
        ckpt_format.save_plain(path, algo, info, self.state())

    def restore(self, ckpt: Any) -> None:
        from . import checkpoint as ckpt_format
        from .modelfile import load_tensors_into

        load_tensors_into(self.network, ckpt.policy, ckpt.model.policy_file)
        state = ckpt_format.plain_state(ckpt, self.state())
        try:
            self.load_state(state)
        except ValueError as err:
            raise ckpt_format.ModelFileError(f"{ckpt.path / ckpt_format.STATE_FILE}: does not fit the run ({err})") from None

    def close(self) -> None:
        for venv in self.venvs:
            venv.close()


def main(args: Args, out_dir: str | Path, resume: bool = False, progress: bool = True, callbacks=None) -> Path:
    """Train ARS into ``out_dir`` (or continue its latest checkpoint); the final model folder."""
    from . import runner
    from .common import seed_everything
    from .modelfile import MODEL_DIR

    if callbacks:
        raise ValueError("callbacks: ars takes no SB3 callbacks")
    run = runner.Run("ars", args, out_dir)
    checkpoint = run.prepare(resume)
    seed_everything(args.seed, args.torch_threads, args.torch_deterministic)
    trainer = Trainer(args)
    if checkpoint is not None:
        trainer.restore(checkpoint)
        print(f"resuming {run.dir} from {checkpoint.path.name} (step {trainer.num_timesteps})")
    build = eval_policy(args)
    best = _Best(run.dir, trainer.num_timesteps if checkpoint is not None else -1)

    def evaluate() -> None:
        trainer.network.set_training_mode(False)
        row = run.evaluate_at(trainer.num_timesteps,
                              lambda layout, sc: build(trainer.network, layout, trainer.normalizer(), sc))
        if args.final_model == "best_validation":
            best.offer(row, trainer)

    per_iteration = args.steps_per_iteration()
    every, ckpt_every = args.eval_every, args.checkpoint_every
    next_eval = trainer.num_timesteps if checkpoint is None else (trainer.num_timesteps // every + 1) * every
    next_ckpt = (trainer.num_timesteps // ckpt_every + 1) * ckpt_every
    last_eval = last_ckpt = trainer.num_timesteps if checkpoint is not None else -1
    stop = _StopRequest()
    bar = _bar(progress, args.total_timesteps, trainer.num_timesteps)
    run.session_start = time.perf_counter()
    run.session_step0 = trainer.num_timesteps
    sim_s = 0.0
    with stop:
        while trainer.num_timesteps + per_iteration <= args.total_timesteps or trainer.num_timesteps == 0:
            if trainer.num_timesteps >= next_eval:
                evaluate()
                last_eval = trainer.num_timesteps
                next_eval = (trainer.num_timesteps // every + 1) * every
            if stop.requested:  # signalled during the evaluation: keep what the iterations so far trained
                if last_ckpt != trainer.num_timesteps:
                    run.save_checkpoint(trainer, writer=trainer.save_checkpoint)
                    last_ckpt = trainer.num_timesteps
                break
            t0 = time.perf_counter()
            summary = trainer.iterate()
            sim_s += time.perf_counter() - t0
            if bar is not None:
                bar.update(per_iteration)
                bar.set_postfix(ret=f"{summary['return_mean']:.0f}", step=f"{summary['step_norm']:.3f}")
            if trainer.num_timesteps >= next_ckpt or stop.requested:
                run.save_checkpoint(trainer, writer=trainer.save_checkpoint)
                last_ckpt = trainer.num_timesteps
                next_ckpt = (trainer.num_timesteps // ckpt_every + 1) * ckpt_every
    if bar is not None:
        bar.close()
    final = run.dir / MODEL_DIR
    if stop.requested:
        print(f"stopped: checkpoint at step {last_ckpt}; continue with --resume")
        trainer.close()
        return final
    if last_eval != trainer.num_timesteps:
        evaluate()
    if last_ckpt != trainer.num_timesteps:
        run.save_checkpoint(trainer, writer=trainer.save_checkpoint)
    if args.final_model == "best_validation":
        best.install(final)
    else:
        trainer.save_model(final)
    _write_timing(run, trainer, sim_s)
    trainer.close()
    return final


class _Best:
    """The best evaluation of a run so far (``final_model: best_validation``): its network in ``best_model/``
    (written whole, then renamed) and its step and score in ``best_model/best.json``. On a resume from step S,
    a best found after S (evaluated after the checkpoint, then interrupted) is dropped: the evaluations.csv
    rows after S are dropped too, and training from S evaluates those steps again."""

    def __init__(self, run_dir: Path, resumed_step: int) -> None:
        import json
        import shutil

        self.dir = run_dir / BEST_DIR
        self.step, self.score = -1, -np.inf
        meta = self.dir / "best.json"
        if resumed_step >= 0 and meta.is_file():
            saved = json.loads(meta.read_text())
            if int(saved["step"]) <= resumed_step:
                self.step, self.score = int(saved["step"]), float(saved["score"])
        if self.step < 0:
            shutil.rmtree(self.dir, ignore_errors=True)

    def offer(self, row: dict[str, Any], trainer: Trainer) -> None:
        """Keep the network now if its evaluation ``row`` beats the best so far."""
        import json
        import shutil

        if not float(row["score"]) > self.score:
            return
        tmp = self.dir.with_name(f".tmp_{BEST_DIR}")
        shutil.rmtree(tmp, ignore_errors=True)
        trainer.save_model(tmp)
        (tmp / "best.json").write_text(json.dumps({"step": int(row["step"]), "score": float(row["score"])}) + "\n")
        shutil.rmtree(self.dir, ignore_errors=True)
        tmp.rename(self.dir)
        self.step, self.score = int(row["step"]), float(row["score"])

    def install(self, final: Path) -> None:
        """The best network as the run's model folder (``final``; best.json stays in best_model/)."""
        import shutil

        if self.step < 0:
            raise RuntimeError(f"final_model best_validation: {self.dir} holds no evaluated network")
        shutil.rmtree(final, ignore_errors=True)
        shutil.copytree(self.dir, final, ignore=shutil.ignore_patterns("best.json"))


def _write_timing(run: Any, trainer: Trainer, iterate_s: float) -> None:
    import json

    steps = trainer.num_timesteps - run.session_step0
    timing = {"session_wall_s": time.perf_counter() - run.session_start, "timesteps": steps, "env_steps": steps,
              "iterations": trainer.iterations, "iterate_s": iterate_s,
              "env_steps_per_s": steps / max(iterate_s, 1e-9), "eval_seconds": run.eval_seconds,
              "checkpoint_seconds": run.ckpt_seconds,
              "note": "rates are over the iterations only (episodes of every perturbed policy and the update), "
                      "without evaluations and checkpoints"}
    (run.dir / "timing.json").write_text(json.dumps(timing, indent=1) + "\n")


def _bar(progress: bool, total: int, initial: int):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, desc="ars", smoothing=0.05)


class _StopRequest:
    """SIGINT / SIGTERM: finish the iteration, write a checkpoint, stop (a second signal stops at once)."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print(f"\n{signal.Signals(signum).name}: writing a checkpoint after this iteration, then stopping "
              "(again to abort now)")

    def __enter__(self) -> _StopRequest:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    from .train import script_main

    script_main("ars")
