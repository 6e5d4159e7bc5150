"""Trained agents behind the benchmark's one policy interface (SB3's ``predict``).

A run's network acts on what it was trained on: normalised observations (the run's frozen
VecNormalize statistics) and, in a residual action mode, a correction to a baseline. These
classes put the pieces back together so that ``apc_env.evaluation.evaluate`` can score a
trained agent exactly like a baseline:

- :class:`AgentPolicy`, single-agent PPO or SAC: obs -> (tracking features,
  :mod:`agents.features`) -> normalise -> network -> (compose with the baseline) -> action;
- :class:`SharedAgentPolicy`, parameter-shared ppo-ma: each turbine's local observation
  is built from the single-agent observation (:func:`agents.multiagent.local_observations`),
  the one network acts for every turbine, and the per-turbine outputs are assembled into
  the farm's action; it works for any number of turbines.

The baseline's integrator state travels in ``state`` (``None`` at the start), as for the
baselines themselves; the networks are feed-forward.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from apc_env.envs.observation import ObservationLayout

from .features import N_FARM_DIFFS, augment_global, augment_local, check_obs_features
from .multiagent import LOCAL_SIZE, local_observations
from .normalization import ObsNormalizer
from .wrappers import ResidualComposer, check_action_mode


class _Composed:
    """Shared plumbing: batch handling, baseline composition."""

    name = "agent"

    def __init__(self, model: Any, layout: ObservationLayout, normalizer: ObsNormalizer | None,
                 action_mode: str, residual_scale: float, obs_features: str) -> None:
        self.model = model
        self.obs_features = check_obs_features(obs_features)
        self.layout = layout
        self.normalizer = normalizer
        self.action_mode = action_mode
        baseline = check_action_mode(action_mode)
        self.composer = None if baseline is None else ResidualComposer(baseline, layout, residual_scale)

    def _network(self, obs: np.ndarray) -> np.ndarray:
        x = self.normalizer(obs) if self.normalizer is not None else obs
        action, _ = self.model.predict(x, deterministic=True)
        return np.asarray(action)

    def _raw(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[1] != self.layout.size:
            raise ValueError(f"observation: expected ({self.layout.size},) or (B, {self.layout.size}), got {obs.shape}")
        raw = self._raw(batch)
        if self.composer is None:
            action = np.clip(raw, -1.0, 1.0).astype(np.float32)
        else:
            start = np.zeros(len(batch), bool) if episode_start is None else np.asarray(episode_start, bool).reshape(-1)
            base, state = self.composer.baseline_action(batch, state, start)
            action = self.composer.compose(base, raw)
        return (action[0], state) if single else (action, state)


class AgentPolicy(_Composed):
    """A single-agent PPO or SAC network over all N turbines (N fixed by training)."""

    def __init__(self, model, layout, normalizer, action_mode, residual_scale, obs_features, name: str = "agent") -> None:
        super().__init__(model, layout, normalizer, action_mode, residual_scale, obs_features)
        n_obs = int(np.prod(model.observation_space.shape))
        extra = 0 if obs_features == "raw" else N_FARM_DIFFS
        per_turbine = 8 if obs_features == "raw" else 9
        if n_obs != augment_global(np.zeros((1, layout.size)), layout.n_turbines, obs_features).shape[1]:
            trained = (n_obs - 8 - extra) // per_turbine
            raise ValueError(
                f"this single-agent model was trained on {trained} turbines (observation size {n_obs}) "
                f"and cannot act on a farm of {layout.n_turbines} turbines"
            )
        self.name = name

    def _raw(self, obs: np.ndarray) -> np.ndarray:
        x = augment_global(obs, self.layout.n_turbines, self.obs_features)
        return self._network(x).reshape(len(obs), self.layout.n_turbines)


class SharedAgentPolicy(_Composed):
    """The parameter-shared network acting for each turbine from its local observation."""

    def __init__(self, model, layout, normalizer, action_mode, residual_scale, obs_features,
                 positions: np.ndarray | None = None, name: str = "agent") -> None:
        super().__init__(model, layout, normalizer, action_mode, residual_scale, obs_features)
        size = augment_local(np.zeros((1, LOCAL_SIZE)), obs_features).shape[-1]
        if int(np.prod(model.observation_space.shape)) != size:
            raise ValueError(f"a parameter-shared model with {obs_features} features takes {size} local features, "
                             f"this one {model.observation_space.shape}")
        if positions is not None and np.shape(positions) != (layout.n_turbines, 2):
            raise ValueError(f"positions: expected ({layout.n_turbines}, 2), got {np.shape(positions)}")
        self.positions = positions
        self.name = name

    def _raw(self, obs: np.ndarray) -> np.ndarray:
        n = self.layout.n_turbines
        local = augment_local(local_observations(obs, n, self.positions), self.obs_features)
        return self._network(local.reshape(len(obs) * n, -1)).reshape(len(obs), n)
