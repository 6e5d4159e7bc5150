"""apc-bench: active power control of waked wind farms, as Gymnasium and PettingZoo environments."""

__version__ = "0.1.0"
