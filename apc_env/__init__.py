"""apc-bench: active power control of waked wind farms, as Gymnasium and PettingZoo environments.

``import apc_env`` registers the Gymnasium ids (``apc_env/WakedFarm-v1`` and ``-v0``) with string
entry points, which needs gymnasium and nothing else: the envs, PettingZoo and the scenario layer
load when an env is made. ``apc_env.parallel_env`` (the PettingZoo env) is reached lazily, so
``import apc_env.core`` or ``import apc_env.metrics`` loads no env (``tests/test_layers.py``).
"""

from typing import Any

__version__ = "0.1.0"

from apc_env.registration import register_envs  # noqa: E402  (gymnasium only)

register_envs()

__all__ = ["__version__", "parallel_env"]


def __getattr__(name: str) -> Any:
    """``apc_env.parallel_env``, imported on first use (PEP 562)."""
    if name == "parallel_env":
        from apc_env.envs.parallel_env import parallel_env

        return parallel_env
    raise AttributeError(f"module 'apc_env' has no attribute {name!r}")
