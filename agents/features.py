"""Observation options: the env's observation as is, or with tracking features appended; frame stacking.

``obs_features`` in an agent config selects one:

- ``raw``: the env's observation (single agent: the layout's D values; ppo-ma: the local
  observation, :mod:`agents.multiagent`);
- ``tracking``: the same plus differences that the tracking task turns on but that are tiny
  next to the values they are taken from, so that after normalisation a network would
  have to learn to subtract two large inputs precisely to see them:

  - per turbine (single agent: all N; ppo-ma: the agent's own): demand - power, in P_rated;
  - farm: reference now minus the reference 1, 10 and 50 steps ago, in N P_rated, and (v1)
    the next step's reference minus the reference now: the rate the farm must follow.

- ``relative``: ``tracking`` plus, per turbine, its thrust, available power, power, wind
  estimate, pitch and rotor speed minus their farm mean (:func:`relative_features`): where a
  turbine stands in its farm, which a parameter-shared policy's local observation lacks.

They are computed from the observation alone (no memory), so a trained policy recomputes
them at predict time (:mod:`agents.policies`) exactly as in training. The indices come from
the env's :class:`~apc_env.envs.observation.ObservationLayout`, so v0 and v1 layouts and
any number of turbines are covered.

``frame_stack`` k > 1 gives the network the last k (featured) observations, oldest first,
concatenated: :class:`FrameStackVecEnv` in training, :class:`FrameStack` (the same
arithmetic on a batch, its frames carried in ``predict``'s state) when acting.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from apc_env.envs.observation import REFERENCE_LAGS, ObservationLayout

OBS_FEATURES = ("raw", "tracking", "relative")
RELATIVE_KEYS = ("thrust_n", "available_power_w", "power_w", "wind_speed_est_m_s", "pitch_rad", "rotor_speed_rad_s")
"""The turbine features whose deviation from the farm mean ``relative`` adds (one per turbine)."""
N_POSITION = 2
"""Position features at the end of a local observation (:mod:`agents.multiagent`)."""


def check_obs_features(mode: str) -> str:
    if mode not in OBS_FEATURES:
        raise ValueError(f"obs_features: expected one of {', '.join(OBS_FEATURES)}, got {mode!r}")
    return mode


def _farm_pairs(layout: ObservationLayout) -> list[tuple[str, str]]:
    """(a, b) farm features whose difference a - b is a tracking feature."""
    pairs = [("farm_reference_w", f"reference_lag{k}_w") for k in REFERENCE_LAGS]
    if "farm_reference_next_w" in layout.slices:
        pairs.append(("farm_reference_next_w", "farm_reference_w"))
    return pairs


def n_farm_diffs(layout: ObservationLayout) -> int:
    """Farm tracking features of a layout: 3 (v0) or 4 (v1)."""
    return len(_farm_pairs(layout))


def global_tracking_features(obs: np.ndarray, layout: ObservationLayout) -> np.ndarray:
    """(B, N + n_farm_diffs) tracking features of single-agent observations (B, D): each turbine's demand minus
    its power, then the farm differences (:func:`_farm_pairs`), as one gather and one subtraction."""
    o = np.asarray(obs, dtype=np.float32)
    minuend, subtrahend = _indices(layout).global_tracking
    return o[:, minuend] - o[:, subtrahend]


def local_index(layout: ObservationLayout) -> dict[str, int]:
    """Feature key -> index in a local observation: the K turbine features, then the F farm ones."""
    return dict(_local_index(tuple(f.key for f in layout.turbine_features), tuple(f.key for f in layout.farm_features)))


@functools.lru_cache(maxsize=64)
def _local_index(turbine_keys: tuple[str, ...], farm_keys: tuple[str, ...]) -> tuple[tuple[str, int], ...]:
    """:func:`local_index` of these feature keys (built once per layout shape)."""
    return tuple((key, i) for i, key in enumerate(turbine_keys + farm_keys))


class _Indices(NamedTuple):
    """The columns the features of a layout read, built once per layout shape (every step of a policy reads them)."""

    global_tracking: tuple[np.ndarray, np.ndarray]  # (minuend, subtrahend) columns of a single-agent observation
    local_tracking: tuple[np.ndarray, np.ndarray]  # the same in a local observation
    relative: np.ndarray  # (N, len(RELATIVE_KEYS)) columns of each turbine's RELATIVE_KEYS


def _indices(layout: ObservationLayout) -> _Indices:
    """:class:`_Indices` of ``layout`` (its columns depend on its turbine count, version and privilege only)."""
    return _indices_of(layout.n_turbines, layout.version, layout.privileged)


@functools.lru_cache(maxsize=64)
def _indices_of(n_turbines: int, version: int, privileged: bool) -> _Indices:
    layout = ObservationLayout(n_turbines, version=version, privileged=privileged)
    s, ix, pairs = layout.slices, local_index(layout), _farm_pairs(layout)
    cols = {key: np.arange(s[key].start, s[key].stop) for key in ("power_demand_w", "power_w", *RELATIVE_KEYS)}
    global_tracking = (np.concatenate([cols["power_demand_w"], [s[a] for a, _ in pairs]]),
                       np.concatenate([cols["power_w"], [s[b] for _, b in pairs]]))
    local_tracking = (np.array([ix["power_demand_w"], *(ix[a] for a, _ in pairs)]),
                      np.array([ix["power_w"], *(ix[b] for _, b in pairs)]))
    relative = np.stack([cols[k] for k in RELATIVE_KEYS], axis=-1)
    for a in (*global_tracking, *local_tracking, relative):
        a.flags.writeable = False
    return _Indices(global_tracking, local_tracking, relative)


def local_size(layout: ObservationLayout) -> int:
    """Size of a local observation: K + F + 2 (18 in v0, 20 in v1)."""
    return len(layout.turbine_features) + len(layout.farm_features) + N_POSITION


def local_tracking_features(local: np.ndarray, layout: ObservationLayout) -> np.ndarray:
    """(..., 1 + n_farm_diffs) tracking features of local observations (..., K + F + 2)."""
    o = np.asarray(local, dtype=np.float32)
    minuend, subtrahend = _indices(layout).local_tracking
    return o[..., minuend] - o[..., subtrahend]


def relative_features(obs: np.ndarray, layout: ObservationLayout) -> np.ndarray:
    """(B, N, len(RELATIVE_KEYS)) each turbine's :data:`RELATIVE_KEYS` minus their farm mean, from
    single-agent observations (B, D): what a policy of one turbine needs to see where it stands in the
    farm (above or below the mean thrust a balanced farm equalises), which its local observation lacks."""
    o = np.asarray(obs, dtype=np.float32)
    values = o[:, _indices(layout).relative]  # (B, N, len(RELATIVE_KEYS)), laid out as np.stack(axis=-1) lays it
    return values - values.mean(axis=1, keepdims=True)


def augment_global(obs: np.ndarray, layout: ObservationLayout, mode: str) -> np.ndarray:
    """Single-agent observations (B, D) with the features of ``mode`` appended."""
    o = np.asarray(obs, dtype=np.float32)
    if mode == "raw":
        return o
    parts = [o, global_tracking_features(o, layout)]
    if mode == "relative":
        parts.append(relative_features(o, layout).transpose(0, 2, 1).reshape(len(o), -1))
    return np.concatenate(parts, axis=1)


def augment_local(local: np.ndarray, layout: ObservationLayout, mode: str) -> np.ndarray:
    """Local observations (..., K + F + 2) with the features of ``mode`` that they determine appended
    (``relative`` needs the other turbines: :func:`agents.multiagent.local_features` adds it)."""
    o = np.asarray(local, dtype=np.float32)
    if mode == "raw":
        return o
    return np.concatenate([o, local_tracking_features(o, layout)], axis=-1)


def global_size(layout: ObservationLayout, mode: str) -> int:
    """The single-agent network's input size per frame."""
    extra = 0 if mode == "raw" else layout.n_turbines + n_farm_diffs(layout)
    return layout.size + extra + (layout.n_turbines * len(RELATIVE_KEYS) if mode == "relative" else 0)


def local_feature_size(layout: ObservationLayout, mode: str) -> int:
    """The shared network's input size per frame."""
    extra = 0 if mode == "raw" else 1 + n_farm_diffs(layout)
    return local_size(layout) + extra + (len(RELATIVE_KEYS) if mode == "relative" else 0)


def _extended(space: spaces.Box, extra: int) -> spaces.Box:
    low = np.concatenate([space.low, np.full(extra, -np.inf, np.float32)])
    high = np.concatenate([space.high, np.full(extra, np.inf, np.float32)])
    return spaces.Box(low, high, dtype=np.float32)


def featured_space(space: spaces.Box, size: int) -> spaces.Box:
    """``space`` extended by unbounded features up to ``size`` values."""
    return space if size == space.shape[0] else _extended(space, size - space.shape[0])


def stacked_space(space: spaces.Box, k: int) -> spaces.Box:
    return space if k == 1 else spaces.Box(np.tile(space.low, k), np.tile(space.high, k), dtype=np.float32)


class TrackingFeaturesVecEnv(VecEnvWrapper):
    """Appends the features of ``mode`` (tracking or relative, :func:`augment_global`) to a single-agent
    VecEnv's observations."""

    def __init__(self, venv: VecEnv, layout: ObservationLayout, mode: str = "tracking") -> None:
        self.layout = layout
        self.mode = check_obs_features(mode)
        super().__init__(venv, observation_space=featured_space(venv.observation_space, global_size(layout, mode)))

    def _aug(self, obs: np.ndarray) -> np.ndarray:
        return augment_global(obs, self.layout, self.mode)

    def reset(self):
        return self._aug(self.venv.reset())

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):
            if "terminal_observation" in infos[i]:
                infos[i]["terminal_observation"] = self._aug(infos[i]["terminal_observation"][None])[0]
        return self._aug(obs), rewards, dones, infos

    def state_dict(self) -> dict:
        """Stateless: the features are a function of the observation alone."""
        return {}

    def load_state_dict(self, saved: dict) -> None:
        pass


def check_frame_stack(k: int) -> int:
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= 64:
        raise ValueError(f"frame_stack: must be an integer in 1..64 (1: no stacking), got {k!r}")
    return k


class FrameStack:
    """The last ``k`` frames of a batch, oldest first, flattened: (B, d) -> (B, k d).

    ``push(frames, obs, start)`` returns the new frames and the stacked observation;
    ``frames`` is None or (B, k, d); where ``start`` is true (and when ``frames`` is None)
    the history is filled with the current observation (the first frame of an episode).
    """

    def __init__(self, k: int) -> None:
        self.k = check_frame_stack(k)

    def push(self, frames: np.ndarray | None, obs: np.ndarray, start: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        o = np.asarray(obs, dtype=np.float32)
        fresh = np.repeat(o[:, None], self.k, axis=1)
        if frames is None:
            new = fresh
        else:
            new = np.concatenate([frames[:, 1:], o[:, None]], axis=1)
            if start is not None and np.any(start):
                new[np.asarray(start, bool)] = fresh[np.asarray(start, bool)]
        return new, new.reshape(len(o), -1)


class FrameStackVecEnv(VecEnvWrapper):
    """:class:`FrameStack` over a VecEnv (SB3's same-step reset: a finished env's next frames start afresh).

    A terminal observation in ``info`` is stacked onto the finished episode's frames. Unlike
    SB3's ``VecFrameStack`` it has ``state_dict`` (the frames), so checkpoints resume exactly.
    """

    def __init__(self, venv: VecEnv, k: int) -> None:
        self.stack = FrameStack(k)
        super().__init__(venv, observation_space=stacked_space(venv.observation_space, k))
        self._frames: np.ndarray | None = None

    def reset(self):
        self._frames, out = self.stack.push(None, self.venv.reset(), None)
        return out

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        done = np.asarray(dones, bool)
        for i in np.flatnonzero(done):
            if "terminal_observation" in infos[i]:
                term = infos[i]["terminal_observation"][None]
                _, infos[i]["terminal_observation"] = self.stack.push(self._frames[i : i + 1], term, None)
                infos[i]["terminal_observation"] = infos[i]["terminal_observation"][0]
        self._frames, out = self.stack.push(self._frames, obs, done)
        return out, rewards, dones, infos

    def state_dict(self) -> dict[str, Any]:
        """The frames of every env."""
        return {"frames": self._frames}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        self._frames = saved["frames"]
