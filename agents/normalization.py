"""VecNormalize statistics stored as plain arrays (``.npz``), not as a pickle.

SB3's ``VecNormalize.save`` pickles the whole wrapper, and unpickling a file runs code. A
run directory here holds ``vecnormalize.npz`` instead: the running mean, variance and count
of the observations and of the discounted returns, and the clipping settings. It is read
with ``np.load(allow_pickle=False)``, rebuilt into a ``VecNormalize`` to resume training
(:func:`restore_vecnormalize`) and into an :class:`ObsNormalizer` to act
(:mod:`agents.policies`), with SB3's exact formula.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

FILE_NAME = "vecnormalize.npz"

_KEYS = (
    "obs_mean", "obs_var", "obs_count", "ret_mean", "ret_var", "ret_count",
    "clip_obs", "clip_reward", "epsilon", "gamma", "norm_obs", "norm_reward",
)


def save_vecnormalize(vn: VecNormalize, path: str | Path) -> None:
    """Write the statistics and settings of ``vn`` to ``path`` (.npz, no objects)."""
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


def read_stats(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a ``vecnormalize.npz`` (refusing pickled objects and missing keys)."""
    with np.load(path, allow_pickle=False) as data:
        missing = [k for k in _KEYS if k not in data.files]
        if missing:
            raise ValueError(f"{path}: not a normalisation file (missing {missing[0]!r})")
        return {k: np.array(data[k]) for k in _KEYS}


def _rms(mean: np.ndarray, var: np.ndarray, count: np.ndarray) -> RunningMeanStd:
    rms = RunningMeanStd(shape=mean.shape)
    rms.mean, rms.var, rms.count = mean.copy(), var.copy(), float(count)
    return rms


def restore_vecnormalize(venv: VecEnv, path: str | Path) -> VecNormalize:
    """A training ``VecNormalize`` over ``venv`` with the statistics saved at ``path``."""
    s = read_stats(path)
    vn = VecNormalize(
        venv,
        training=True,
        norm_obs=bool(s["norm_obs"]),
        norm_reward=bool(s["norm_reward"]),
        clip_obs=float(s["clip_obs"]),
        clip_reward=float(s["clip_reward"]),
        gamma=float(s["gamma"]),
        epsilon=float(s["epsilon"]),
    )
    if vn.obs_rms.mean.shape != s["obs_mean"].shape:
        raise ValueError(f"{path}: observation statistics of shape {s['obs_mean'].shape}, env has {vn.obs_rms.mean.shape}")
    vn.obs_rms = _rms(s["obs_mean"], s["obs_var"], s["obs_count"])
    vn.ret_rms = _rms(s["ret_mean"], s["ret_var"], s["ret_count"])
    return vn


class ObsNormalizer:
    """SB3's observation normalisation, frozen: clip((obs - mean) / sqrt(var + eps), +-clip)."""

    def __init__(self, mean: np.ndarray, var: np.ndarray, clip: float, epsilon: float) -> None:
        self.mean = np.array(mean, dtype=np.float64)
        self.var = np.array(var, dtype=np.float64)
        self.clip = float(clip)
        self.epsilon = float(epsilon)

    @classmethod
    def from_file(cls, path: str | Path) -> ObsNormalizer | None:
        """The normaliser of a saved run, or None when the run did not normalise observations."""
        s = read_stats(path)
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
        z = np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip, self.clip)
        return z.astype(np.float32)
