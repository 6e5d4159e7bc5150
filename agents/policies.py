"""Trained agents behind the benchmark's one policy interface (SB3's ``predict``).

A run's network acts on what it was trained on: normalised observations (the run's frozen
VecNormalize statistics) and, in a residual action mode, a correction to a baseline. These
classes put the pieces back together so that ``apc_env.evaluation.evaluate`` can score a
trained agent exactly like a baseline:

- :class:`AgentPolicy`, single-agent PPO, SAC or recurrent PPO: obs -> (tracking features,
  :mod:`agents.features`) -> (frame stack) -> normalise -> network -> dispatch (the action
  mode: identity, increment, or composition with the baseline) -> action;
- :class:`SharedAgentPolicy`, parameter-shared ppo-ma: each turbine's local observation
  is built from the single-agent observation (:func:`agents.multiagent.local_observations`),
  the one network acts for every turbine, and the per-turbine outputs are assembled into
  the farm's action; it works for any number of turbines.

``predict``'s state is ``(dispatch state, frames, recurrent state)`` (``None`` at the start):
the baseline's integrators or the previous action (:class:`agents.wrappers.Dispatch`), the
last ``frame_stack`` featured observations (:class:`agents.features.FrameStack`), and a
recurrent network's hidden state; ``episode_start`` resets each of them.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from apc_env.envs.observation import ObservationLayout

from .features import FrameStack, augment_global, global_size, local_feature_size
from .multiagent import local_features
from .normalization import ObsNormalizer
from .wrappers import Dispatch


class MeanAction:
    """The deterministic action of an SB3 Gaussian MLP policy (PPO's ``MlpPolicy``) on a batch, computed
    like ``policy.predict(x, deterministic=True)`` (the same tensors, bitwise) without SB3's per-call
    overhead (training-mode switch, distribution objects): the actor's mean, clipped to the action space."""

    def __init__(self, policy: Any) -> None:
        policy.set_training_mode(False)
        self.policy = policy
        self.low = policy.action_space.low
        self.high = policy.action_space.high
        self.shape = policy.action_space.shape
        self.layers = _plain_layers(policy)

    @classmethod
    def applies(cls, model: Any) -> bool:
        """Whether ``model`` (an SB3 algorithm or its policy) is a policy this path computes exactly."""
        from gymnasium import spaces
        from stable_baselines3.common.distributions import DiagGaussianDistribution
        from stable_baselines3.common.policies import ActorCriticPolicy

        policy = getattr(model, "policy", model)
        return (type(policy) is ActorCriticPolicy and isinstance(policy.action_dist, DiagGaussianDistribution)
                and isinstance(policy.action_space, spaces.Box) and not policy.squash_output
                and isinstance(policy.observation_space, spaces.Box))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        import torch

        p = self.policy
        with torch.no_grad():
            # a copy, as SB3's obs_to_tensor makes: a fresh allocation, so the kernels see the same alignment
            x = torch.as_tensor(np.array(x), device=p.device).float()
            if self.layers is None:
                mean = p.action_net(p.mlp_extractor.forward_actor(p.pi_features_extractor(x)))
            else:  # the modules' own functions on their own tensors, without nn.Module's per-call dispatch
                mean = x.flatten(1)
                for fn, weight, bias in self.layers:
                    mean = fn(mean) if weight is None else fn(mean, weight, bias)
        return np.clip(mean.cpu().numpy().reshape((-1, *self.shape)), self.low, self.high)


def _plain_layers(policy: Any) -> tuple[tuple[Any, Any, Any], ...] | None:
    """The actor of an SB3 ``MlpPolicy`` (flatten, ``mlp_extractor.policy_net``, ``action_net``) as steps
    ``(function, weight, bias)``, the functions the modules' ``forward`` calls (``F.linear`` on the module's own
    tensors, ``torch.tanh``, ``torch.relu``), when it is made of ``nn.Flatten``, ``nn.Linear``, ``nn.Tanh`` and
    ``nn.ReLU`` only; None otherwise (the modules are called)."""
    import torch
    from torch import nn

    flatten = getattr(policy.pi_features_extractor, "flatten", None)
    if type(flatten) is not nn.Flatten or (flatten.start_dim, flatten.end_dim) != (1, -1):
        return None
    activations = {nn.Tanh: torch.tanh, nn.ReLU: torch.relu}
    steps = []
    for m in (*policy.mlp_extractor.policy_net, policy.action_net):
        if type(m) is nn.Linear:
            steps.append((nn.functional.linear, m.weight, m.bias))
        elif type(m) in activations:
            steps.append((activations[type(m)], None, None))
        else:
            return None
    return tuple(steps)


@contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run the block on one torch intra-op thread, then give the caller back its own count.

    A policy's network acts on a few hundred rows of a small MLP per step, where torch's threads gain nothing,
    and beside other work they wait for each other: the leaderboard's ARS job of 20 farms took 144.7 s with
    torch's default 2 threads and 8.4 s with 1, at a load average of 4.8 on 2 cores (`docs/speed.md`). The
    results are those of one thread, as in the leaderboard's worker processes.
    """
    import torch

    saved = torch.get_num_threads()
    if saved == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(saved)


class _Composed:
    """Shared plumbing: batch handling, features, frames, normalisation, the network, the dispatch."""

    name = "agent"
    rows_per_farm = 1

    def __init__(self, model: Any, layout: ObservationLayout, normalizer: ObsNormalizer | None,
                 action_mode: str, residual_scale: float, obs_features: str, frame_stack: int = 1,
                 recurrent: bool = False) -> None:
        self.model = model
        self.obs_features = obs_features
        self.layout = layout
        self.normalizer = normalizer
        self.action_mode = action_mode
        self.dispatch = Dispatch(action_mode, layout, residual_scale)
        self.stack = FrameStack(frame_stack) if frame_stack > 1 else None
        self.frame_stack = frame_stack
        self.recurrent = recurrent
        self.mean_action = MeanAction(getattr(model, "policy", model)) if not recurrent and MeanAction.applies(model) else None

    block_farms: int | None = None
    """When set, the network acts on blocks of this many farms' rows at a time (the last block may be
    shorter). torch's matrix products can differ in the last bit with the batch size, so an evaluation
    that batches several scenarios sets this to one scenario's batch to compute each scenario's actions
    bitwise as when it runs alone (:meth:`agents.runner.Run.evaluate`)."""

    def _features(self, obs: np.ndarray) -> np.ndarray:
        """(B * rows_per_farm, d) network inputs of one frame."""
        raise NotImplementedError

    def _network(self, x: np.ndarray, hidden: Any, row_start: np.ndarray) -> tuple[np.ndarray, Any]:
        """The network's deterministic output on network inputs ``x`` and (recurrent) its next hidden state."""
        if self.recurrent:
            return self.model.predict(x, state=hidden, episode_start=row_start, deterministic=True)
        if self.mean_action is not None:
            return self.mean_action(x), None
        return self.model.predict(x, deterministic=True)[0], None

    def _network_blocks(self, x: np.ndarray, hidden: Any, row_start: np.ndarray) -> tuple[np.ndarray, Any]:
        """:meth:`_network` on blocks of ``block_farms`` farms (all rows at once when it is None)."""
        rows = None if self.block_farms is None else self.block_farms * self.rows_per_farm
        if rows is None or len(x) <= rows:
            return self._network(x, hidden, row_start)
        outs, states = [], []
        for i in range(0, len(x), rows):
            part = None if hidden is None else tuple(h[:, i : i + rows] for h in hidden)
            out, part = self._network(x[i : i + rows], part, row_start[i : i + rows])
            outs.append(np.asarray(out))
            states.append(part)
        if states[0] is None:
            return np.concatenate(outs), None
        return np.concatenate(outs), tuple(np.concatenate(h, axis=1) for h in zip(*states))

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[1] != self.layout.size:
            raise ValueError(f"observation: expected ({self.layout.size},) or (B, {self.layout.size}), got {obs.shape}")
        b = len(batch)
        start = np.zeros(b, bool) if episode_start is None else np.asarray(episode_start, bool).reshape(-1)
        dispatch_state, frames, hidden = (None, None, None) if state is None else state
        x = self._features(batch)
        row_start = np.repeat(start, self.rows_per_farm)
        if self.stack is not None:
            frames, x = self.stack.push(frames, x, row_start)
        if self.normalizer is not None:
            x = self.normalizer(x)
        with one_torch_thread():
            out, hidden = self._network_blocks(x, hidden, row_start)
        out = np.asarray(out).reshape(b, self.layout.n_turbines)
        action, dispatch_state = self.dispatch.act(batch, dispatch_state, start, out)
        state = (dispatch_state, frames, hidden)
        return (action[0], state) if single else (action, state)


class AgentPolicy(_Composed):
    """A single-agent PPO, SAC or recurrent PPO network over all N turbines (N fixed by training)."""

    def __init__(self, model, layout, normalizer, action_mode, residual_scale, obs_features, frame_stack: int = 1,
                 recurrent: bool = False, name: str = "agent") -> None:
        super().__init__(model, layout, normalizer, action_mode, residual_scale, obs_features, frame_stack, recurrent)
        n_obs = int(np.prod(model.observation_space.shape))
        if n_obs != global_size(layout, obs_features) * frame_stack:
            n_act = int(np.prod(model.action_space.shape))
            raise ValueError(
                f"this single-agent model was trained on {n_act} turbines (observation size {n_obs}) "
                f"and cannot act on a farm of {layout.n_turbines} turbines (observation v{layout.version})"
            )
        self.name = name

    def _features(self, obs: np.ndarray) -> np.ndarray:
        return augment_global(obs, self.layout, self.obs_features)


class SharedAgentPolicy(_Composed):
    """The parameter-shared network acting for each turbine from its local observation."""

    def __init__(self, model, layout, normalizer, action_mode, residual_scale, obs_features,
                 positions: np.ndarray | None = None, frame_stack: int = 1, name: str = "agent") -> None:
        super().__init__(model, layout, normalizer, action_mode, residual_scale, obs_features, frame_stack)
        size = local_feature_size(layout, obs_features) * frame_stack
        if int(np.prod(model.observation_space.shape)) != size:
            raise ValueError(f"a parameter-shared model with {obs_features} features on observation v{layout.version} "
                             f"takes {size} local features, this one {model.observation_space.shape}")
        if positions is not None and np.shape(positions) != (layout.n_turbines, 2):
            raise ValueError(f"positions: expected ({layout.n_turbines}, 2), got {np.shape(positions)}")
        self.positions = positions
        self.rows_per_farm = layout.n_turbines
        self.name = name

    def _features(self, obs: np.ndarray) -> np.ndarray:
        local = local_features(obs, self.layout, self.obs_features, self.positions)
        return local.reshape(len(obs) * self.layout.n_turbines, -1)
