"""VecNormalize statistics stored as plain arrays (``.npz``), not as a pickle.

SB3's ``VecNormalize.save`` pickles the whole wrapper, and unpickling a file runs code. A
saved model holds ``vecnormalize.npz`` instead: the running mean, variance and count of the
observations and of the discounted returns, and the clipping settings. It is read as plain
arrays with exactly these keys, each member's size checked before it is read
(:func:`agents.safefiles.read_arrays`); :func:`read_stats` then checks the values: float64
statistics, finite, variances and counts non-negative, the observation statistics of the
model's observation shape, and the settings those of the model's ``config.yaml``
(``norm_obs``, ``norm_reward`` and ``clip_obs`` must agree with it: a file never overrides
the config). It is rebuilt into an :class:`ObsNormalizer` to act (:mod:`agents.policies`),
with SB3's exact formula. A training checkpoint keeps the whole wrapper state
(:mod:`agents.checkpoint`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numba import njit
from stable_baselines3.common.vec_env import VecNormalize

from apc_env.core.numba_cache import invalidate_stale_cache

from . import limits
from .safefiles import ModelFileError, read_arrays

invalidate_stale_cache(__file__, [Path(__file__)], "normalization")

FILE_NAME = "vecnormalize.npz"
NORM_EPSILON = 1e-8
"""SB3's VecNormalize epsilon: clip((x - mean) / sqrt(var + eps), +-clip_obs). Trainers that keep their own
statistics (agents.ars, agents.rllib_ppo_ma) normalise with it too."""

_KEYS = (
    "obs_mean", "obs_var", "obs_count", "ret_mean", "ret_var", "ret_count",
    "clip_obs", "clip_reward", "epsilon", "gamma", "norm_obs", "norm_reward",
)


def save_vecnormalize(vn: VecNormalize | dict[str, np.ndarray], path: str | Path) -> None:
    """Write the statistics and settings of ``vn`` (a VecNormalize, or :func:`read_stats`' arrays) to ``path``."""
    if isinstance(vn, dict):
        np.savez(path, **{k: np.asarray(vn[k]) for k in _KEYS})
        return
    np.savez(
        path,
        obs_mean=np.asarray(vn.obs_rms.mean, dtype=np.float64),
        obs_var=np.asarray(vn.obs_rms.var, dtype=np.float64),
        obs_count=np.float64(vn.obs_rms.count),
        ret_mean=np.asarray(vn.ret_rms.mean, dtype=np.float64),
        ret_var=np.asarray(vn.ret_rms.var, dtype=np.float64),
        ret_count=np.float64(vn.ret_rms.count),
        clip_obs=np.float64(vn.clip_obs),
        clip_reward=np.float64(vn.clip_reward),
        epsilon=np.float64(vn.epsilon),
        gamma=np.float64(vn.gamma),
        norm_obs=np.bool_(vn.norm_obs),
        norm_reward=np.bool_(vn.norm_reward),
    )


def merge_moments(mean: np.ndarray, var: np.ndarray, count: float, batch_mean: np.ndarray, batch_var: np.ndarray,
                  n: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Chan's parallel update: the (mean, var, count) of the rows seen so far and a batch of ``n`` more."""
    delta, total = batch_mean - mean, count + n
    m2 = var * count + batch_var * n + delta**2 * count * n / total
    return mean + delta * n / total, m2 / total, total


def observation_stats(mean: np.ndarray, var: np.ndarray, count: float, clip_obs: float,
                      gamma: float) -> dict[str, np.ndarray]:
    """The arrays of a ``vecnormalize.npz`` for a trainer that normalises observations only (its own
    running statistics, no return statistics: ``norm_reward`` false)."""
    return {"obs_mean": np.asarray(mean, np.float64).copy(), "obs_var": np.asarray(var, np.float64).copy(),
            "obs_count": np.float64(count), "ret_mean": np.float64(0.0), "ret_var": np.float64(1.0),
            "ret_count": np.float64(0.0), "clip_obs": np.float64(clip_obs), "clip_reward": np.float64(10.0),
            "epsilon": np.float64(NORM_EPSILON), "gamma": np.float64(gamma), "norm_obs": np.bool_(True),
            "norm_reward": np.bool_(False)}


_FLAGS = ("norm_obs", "norm_reward")
_POSITIVE = ("clip_obs", "clip_reward", "epsilon", "gamma")
_NON_NEGATIVE = ("obs_var", "obs_count", "ret_var", "ret_count")


def read_stats(path: str | Path, args: Any = None, observation_shape: tuple[int, ...] | None = None) -> dict[str, np.ndarray]:
    """The arrays of a ``vecnormalize.npz``, checked (see the module docstring; ModelFileError naming the member).

    ``args`` (the model's config) and ``observation_shape`` (its ``model.json``), when given,
    are what the statistics must agree with.
    """
    path = Path(path)
    s = read_arrays(path, _KEYS, limits.MAX_NORM_BYTES)

    def refuse(key: str, what: str) -> None:
        raise ModelFileError(f"{path}: member '{key}': {what}")

    for key, value in s.items():
        want = np.bool_ if key in _FLAGS else np.float64
        if value.dtype != want:
            refuse(key, f"dtype {value.dtype}, the format's {np.dtype(want)}")
        if key not in ("obs_mean", "obs_var") and value.shape != ():
            refuse(key, f"shape {value.shape}, expected a scalar")
    for key in ("obs_mean", "obs_var"):
        shape = s[key].shape
        if observation_shape is not None and shape != tuple(observation_shape):
            refuse(key, f"shape {shape}, but model.json's observation_shape is {tuple(observation_shape)}")
        if len(shape) != 1 or shape[0] > limits.MAX_OBSERVATION_SIZE:
            refuse(key, f"shape {shape}, expected one value per observation element")
    for key in _NON_NEGATIVE:
        if (s[key] < 0).any():
            refuse(key, "negative values (a variance or a count)")
    for key, most in (("obs_mean", limits.MAX_STATISTIC), ("ret_mean", limits.MAX_STATISTIC),
                      ("obs_var", limits.MAX_STATISTIC**2), ("ret_var", limits.MAX_STATISTIC**2)):
        if (np.abs(s[key]) > most).any():
            refuse(key, f"values beyond {most:.0e} (observation features are of order one)")
    for key in _POSITIVE:
        if not float(s[key]) > 0:
            refuse(key, f"{float(s[key])!r}, must be > 0")
    if not float(s["epsilon"]) < 1 or not float(s["gamma"]) <= 1:
        refuse("epsilon" if not float(s["epsilon"]) < 1 else "gamma", "out of range (epsilon < 1, gamma <= 1)")
    if args is not None:
        for key in _FLAGS:
            if bool(s[key]) != bool(getattr(args, key)):
                refuse(key, f"{bool(s[key])}, but config.yaml says {key}: {str(getattr(args, key)).lower()} "
                            "(the statistics must agree with the config)")
        if args.norm_obs and float(s["clip_obs"]) != float(args.clip_obs):
            refuse("clip_obs", f"{float(s['clip_obs'])!r}, but config.yaml says clip_obs: {args.clip_obs!r}")
    return s


class ObsNormalizer:
    """SB3's observation normalisation, frozen: clip((obs - mean) / sqrt(var + eps), +-clip)."""

    def __init__(self, mean: np.ndarray, var: np.ndarray, clip: float, epsilon: float) -> None:
        self.mean = np.array(mean, dtype=np.float64)
        self.var = np.array(var, dtype=np.float64)
        self.clip = float(clip)
        self.epsilon = float(epsilon)
        self._std = np.sqrt(self.var + self.epsilon)  # the divisor, once (a snapshot never changes)

    @classmethod
    def from_file(cls, path: str | Path, args: Any = None,
                  observation_shape: tuple[int, ...] | None = None) -> ObsNormalizer | None:
        """The normaliser of a saved run, or None when the run did not normalise observations
        (checked against the run's config and observation shape, when given: :func:`read_stats`)."""
        s = read_stats(path, args, observation_shape)
        if not bool(s["norm_obs"]):
            return None
        return cls(s["obs_mean"], s["obs_var"], float(s["clip_obs"]), float(s["epsilon"]))

    @classmethod
    def from_vecnormalize(cls, vn: VecNormalize) -> ObsNormalizer | None:
        """A snapshot of a training ``VecNormalize`` (None when it does not normalise observations)."""
        if not vn.norm_obs:
            return None
        return cls(vn.obs_rms.mean, vn.obs_rms.var, vn.clip_obs, vn.epsilon)

    @property
    def size(self) -> int:
        return int(self.mean.shape[-1])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The float32 normalised batch (B, D) or observation (D,) (a batch in one compiled pass)."""
        if obs.ndim == 2 and obs.shape[1] == self.mean.shape[0] and obs.dtype in (np.float32, np.float64):
            out = np.empty(obs.shape, np.float32)
            _normalize(obs, self.mean, self._std, self.clip, out)
            return out
        return self.numpy(obs)

    def numpy(self, obs: np.ndarray) -> np.ndarray:
        """:meth:`__call__` in numpy: the reference the compiled pass equals to the bit."""
        z = np.minimum(np.maximum((obs - self.mean) / self._std, -self.clip), self.clip)  # np.clip's values
        return z.astype(np.float32)


@njit(cache=True)
def _normalize(obs, mean, std, clip, out):  # pragma: no cover - compiled
    """``ObsNormalizer.numpy`` of a (B, D) batch into ``out``, element by element with numpy's operations:
    the float64 difference and quotient, ``np.maximum`` then ``np.minimum`` (a NaN stays NaN), float32 last."""
    for b in range(obs.shape[0]):
        for j in range(obs.shape[1]):
            z = (np.float64(obs[b, j]) - mean[j]) / std[j]
            if z < -clip:
                z = -clip
            if z > clip:
                z = clip
            out[b, j] = np.float32(z)
