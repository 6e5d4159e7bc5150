"""The ``info`` entries every env returns: their keys, and the per-turbine ones read from the state's blocks."""

from __future__ import annotations

import math

import numpy as np

from apc_env.core.state import CTL, FLAG

__all__ = ["FARM_INFO_KEYS", "INFO_KEYS", "TURBINE_INFO_KEYS", "turbine_info"]

_RAD_S_TO_RPM = 30.0 / math.pi
_RAD_TO_DEG = 180.0 / math.pi

TURBINE_INFO_KEYS: tuple[str, ...] = (
    "power_w",
    "power_demand_w",
    "thrust_n",
    "rotor_speed_rpm",
    "pitch_deg",
    "gen_torque_nm",
    "wind_speed_m_s",
    "wind_speed_est_m_s",
    "available_power_w",
    "saturated",
    "in_service",
)
"""Per-turbine ``info`` entries (arrays of length N)."""
FARM_INFO_KEYS: tuple[str, ...] = ("farm_power_w", "farm_reference_w", "time_s")
"""Farm ``info`` entries (floats)."""
INFO_KEYS: tuple[str, ...] = TURBINE_INFO_KEYS + FARM_INFO_KEYS
"""The measurement ``info`` keys; with the reward terms of the env's version
(:func:`.episodes.reward_info_keys`) they are the keys after reset (reward terms zero) and at every
step: the same keys at both, as clients that size their specs from ``reset()`` (TorchRL) need."""


_INFO_ROWS_LIVE: dict[str, int] = {
    "power_w": CTL["power_w"], "power_demand_w": CTL["power_demand_w"], "thrust_n": CTL["thrust_n"],
    "rotor_speed_rpm": CTL["rotor_speed_rad_s"], "pitch_deg": CTL["pitch_rad"], "gen_torque_nm": CTL["gen_torque_nm"],
    "wind_speed_m_s": CTL["wind_speed_m_s"], "wind_speed_est_m_s": CTL["wind_speed_est_m_s"],
    "available_power_w": CTL["available_power_w"],
}
"""The ``ctl`` row behind each per-turbine float ``info`` entry (rotor speed and pitch before their unit change)."""


def turbine_info(ctl: np.ndarray, flags: np.ndarray) -> dict[str, np.ndarray]:
    """The per-turbine ``info`` entries from a ``ctl`` block and a flags block (one farm's or a batch's):
    rows of the blocks, rotor speed and pitch in rpm and degrees (new arrays), the two flags."""
    info = {key: ctl[row] for key, row in _INFO_ROWS_LIVE.items()}
    info["rotor_speed_rpm"] = info["rotor_speed_rpm"] * _RAD_S_TO_RPM
    info["pitch_deg"] = info["pitch_deg"] * _RAD_TO_DEG
    info["saturated"], info["in_service"] = flags[FLAG["saturated"]], flags[FLAG["in_service"]]
    return info
