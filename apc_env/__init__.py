"""apc-bench: active power control of waked wind farms, as Gymnasium and PettingZoo environments."""

__version__ = "0.1.0"

# Importing the adapters registers the Gymnasium id apc_env/WakedFarm-v0.
from apc_env.envs import parallel_env  # noqa: E402

__all__ = ["__version__", "parallel_env"]
