"""Gymnasium registration of ``apc_env/WakedFarm-v0`` (bump the version when results could change)."""

from __future__ import annotations

import gymnasium

__all__ = ["ENV_ID", "register_envs"]

ENV_ID = "apc_env/WakedFarm-v0"
"""The Gymnasium id of the waked-farm env (DESIGN.md section 6)."""


def register_envs() -> None:
    """Register the env ids once (idempotent: importing twice does not warn)."""
    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(
        id=ENV_ID,
        entry_point="apc_env.envs.gym_env:WakedFarmEnv",
        vector_entry_point="apc_env.envs.vector_env:WakedFarmVectorEnv",
        max_episode_steps=None,  # the env truncates itself at the scenario's length
    )
