"""Gymnasium registration of ``apc_env/WakedFarm-v1`` and ``-v0`` (bump the version when results could change).

The one owner of the ids. String entry points, so registering needs gymnasium and nothing else:
``import apc_env`` runs :func:`register_envs` without loading :mod:`apc_env.envs`, PettingZoo or the
scenario layer; they load when an env is made.
"""

from __future__ import annotations

import gymnasium

__all__ = ["ENV_ID", "ENV_ID_V0", "ENV_IDS", "env_version", "register_envs"]

ENV_ID = "apc_env/WakedFarm-v1"
"""The Gymnasium id of the waked-farm env: the scored task (the one owner of this string)."""
ENV_ID_V0 = "apc_env/WakedFarm-v0"
"""The first version, kept loadable for agents trained on it (its observation and reward)."""
ENV_IDS: dict[str, int] = {ENV_ID_V0: 0, ENV_ID: 1}
"""Every registered id and its version."""


def env_version(env_id: str) -> int:
    """The version of a registered id (ValueError for another)."""
    try:
        return ENV_IDS[env_id]
    except KeyError:
        raise ValueError(f"env id: unknown {env_id!r}; known: {', '.join(ENV_IDS)}") from None


def register_envs() -> None:
    """Register the env ids once (idempotent: importing twice does not warn)."""
    for env_id, version in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="apc_env.envs.gym_env:WakedFarmEnv",
            vector_entry_point="apc_env.envs.vector_env:WakedFarmVectorEnv",
            max_episode_steps=None,  # the env truncates itself at the scenario's length
            kwargs={"version": version},
        )
