"""Gymnasium, vector and PettingZoo adapters over the batched farm core (no physics here).

- ``WakedFarmEnv``: the single-agent env, registered as ``apc_env/WakedFarm-v1`` (and ``-v0``) by
  :mod:`apc_env.registration`.
- ``WakedFarmVectorEnv``: the native batched ``gymnasium.vector.VectorEnv`` (its vector
  entry point).
- ``WakedFarmParallelEnv``: the PettingZoo ``ParallelEnv`` (made by ``apc_env.parallel_env``;
  ``apc_env.envs.parallel_env`` is its module).
- ``ObservationLayout``, ``demand_to_action``, ``action_to_demand``: the observation
  and action conventions.
- ``apc_env.envs.episodes``: the batched bookkeeping (scenario draws, reference, action
  mapping, observation, reward, info) that all adapters share, so it is written once.
The stable-baselines3 ``VecEnv`` bridge lives in ``agents.sb3_bridge`` (it imports torch,
which the library never does).
"""

from importlib import import_module
from typing import Any

_HOME = {
    "FARM_INFO_KEYS": "episodes", "INFO_KEYS": "episodes", "REWARD_INFO_KEYS": "episodes", "TURBINE_INFO_KEYS": "episodes",
    "WakedFarmEnv": "gym_env", "ObservationLayout": "observation", "action_to_demand": "observation",
    "demand_to_action": "observation", "WakedFarmParallelEnv": "parallel_env",
    "WakedFarmVectorEnv": "vector_env",
}
"""Where each public name lives: imported on first use (PEP 562), so that importing the package loads
no adapter, PettingZoo or scenario layer. The ids (``ENV_ID``, ``register_envs``) live in
:mod:`apc_env.registration`, which ``import apc_env`` runs without loading this package."""

__all__ = [
    "FARM_INFO_KEYS",
    "INFO_KEYS",
    "REWARD_INFO_KEYS",
    "TURBINE_INFO_KEYS",
    "ObservationLayout",
    "WakedFarmEnv",
    "WakedFarmParallelEnv",
    "WakedFarmVectorEnv",
    "action_to_demand",
    "demand_to_action",
]


def __getattr__(name: str) -> Any:
    if name in _HOME:
        value = getattr(import_module(f".{_HOME[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
