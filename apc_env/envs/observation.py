"""What the agent sees and how its actions map to set points: pure scaling, no physics.

:class:`ObservationLayout` packs measurements (SI units) into the flat float32 vector of the
single-agent env and unpacks it again, so that a controller can act from the observation
alone (``env.unwrapped.obs_layout.decode(obs)``). The layout is feature-major: feature k
of turbine i sits at index ``k * N + i``, then the farm features follow.

=====  =========================  ===========================  ===============  ===========
index  feature                    decode key (SI)              normalisation    bounds
=====  =========================  ===========================  ===============  ===========
0N+i   electrical power           ``power_w``                  / P_rated        [0, 10]
1N+i   power demand (applied)     ``power_demand_w``           / P_rated        [0, 1]
2N+i   rotor thrust               ``thrust_n``                 / 1e6 N          [-10, 10]
3N+i   rotor speed                ``rotor_speed_rad_s``        / 12.1 rpm       [0, 10]
4N+i   blade pitch                ``pitch_rad``                / 30 deg         [0, 3]
5N+i   estimated wind speed       ``wind_speed_est_m_s``       / 25 m/s         [-10, 10]
6N+i   available power            ``available_power_w``        / P_rated        [-10, 1]
7N+i   saturated flag             ``saturated`` (bool)         0 or 1           [0, 1]
8N     farm reference now         ``farm_reference_w``         / (N P_rated)    [0, 1]
8N+1   farm power                 ``farm_power_w``             / (N P_rated)    [0, 10]
8N+2   farm error, ref - power    ``farm_error_w``             / (N P_rated)    [-10, 10]
8N+3   reference 1 step ago       ``reference_lag1_w``         / (N P_rated)    [0, 1]
8N+4   reference 10 steps ago     ``reference_lag10_w``        / (N P_rated)    [0, 1]
8N+5   reference 50 steps ago     ``reference_lag50_w``        / (N P_rated)    [0, 1]
8N+6   time / episode length      ``time_fraction``            --               [0, 1]
8N+7   signal started flag        ``signal_started`` (bool)    0 or 1           [0, 1]
=====  =========================  ===========================  ===============  ===========

Bounds are physical where the quantity is bounded (demands and references are clipped to
rated, pitch to 0..90 deg, available power to rated) and generous (+-10) where it is not in
principle; they never clip the observation. Reference lags before the episode start repeat
the reference at t = 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = [
    "FARM_FEATURES",
    "TURBINE_FEATURES",
    "Feature",
    "ObservationLayout",
    "action_to_demand",
    "demand_to_action",
]

RATED_ROTOR_SPEED_RAD_S = 12.1 * 2.0 * np.pi / 60.0
"""Normalisation of the rotor speed: NREL 5 MW rated rotor speed, 12.1 rpm in rad/s."""


@dataclass(frozen=True)
class Feature:
    """One observation feature: decode key, scale (obs = value / scale), bounds, unit."""

    key: str
    scale: str | float  # a float, or the name of a layout attribute (rated or farm power)
    low: float
    high: float
    unit: str
    boolean: bool = False


TURBINE_FEATURES: tuple[Feature, ...] = (
    Feature("power_w", "rated", 0.0, 10.0, "W"),
    Feature("power_demand_w", "rated", 0.0, 1.0, "W"),
    Feature("thrust_n", 1e6, -10.0, 10.0, "N"),
    Feature("rotor_speed_rad_s", RATED_ROTOR_SPEED_RAD_S, 0.0, 10.0, "rad/s"),
    Feature("pitch_rad", float(np.deg2rad(30.0)), 0.0, 3.0, "rad"),
    Feature("wind_speed_est_m_s", 25.0, -10.0, 10.0, "m/s"),
    Feature("available_power_w", "rated", -10.0, 1.0, "W"),
    Feature("saturated", 1.0, 0.0, 1.0, "-", boolean=True),
)
"""Per-turbine features in observation order (feature-major: index k * N + i)."""

FARM_FEATURES: tuple[Feature, ...] = (
    Feature("farm_reference_w", "farm", 0.0, 1.0, "W"),
    Feature("farm_power_w", "farm", 0.0, 10.0, "W"),
    Feature("farm_error_w", "farm", -10.0, 10.0, "W"),
    Feature("reference_lag1_w", "farm", 0.0, 1.0, "W"),
    Feature("reference_lag10_w", "farm", 0.0, 1.0, "W"),
    Feature("reference_lag50_w", "farm", 0.0, 1.0, "W"),
    Feature("time_fraction", 1.0, 0.0, 1.0, "-"),
    Feature("signal_started", 1.0, 0.0, 1.0, "-", boolean=True),
)
"""Farm features in observation order, after the 8 N turbine features."""

REFERENCE_LAGS: tuple[int, ...] = (1, 10, 50)
"""Control steps of the three lagged references (``reference_lag{k}_w``)."""


def demand_to_action(demand_w: Any, rated_power_w: float = 5e6) -> np.ndarray:
    """The action in [-1, 1] that asks for ``demand_w`` (W): a = 2 demand / P_rated - 1."""
    return (2.0 / rated_power_w) * np.asarray(demand_w, dtype=float) - 1.0


def action_to_demand(action: Any, rated_power_w: float = 5e6) -> np.ndarray:
    """Power demand (W) of an action: (min(max(a, -1), 1) + 1) / 2 P_rated.

    Finite values outside [-1, 1] are clipped; checking shape and finiteness is the env's job.
    """
    a = np.asarray(action, dtype=float)
    return (np.minimum(np.maximum(a, -1.0), 1.0) + 1.0) * (0.5 * rated_power_w)


class ObservationLayout:
    """Encoder and decoder of the flat single-agent observation (see the module table).

    ``encode(**values)`` takes the decode keys (``farm_error_w`` is optional: it defaults
    to reference minus power) as arrays with a leading batch shape, per-turbine values
    ``(..., N)`` and farm values ``(...,)``, and returns float32 ``(..., D)``; ``pack`` is
    the same from arrays in feature order (what the envs call every step).
    ``decode(obs)`` accepts ``(D,)`` or ``(B, D)`` and returns SI values with the matching
    leading shape (``saturated`` and ``signal_started`` as bool).
    """

    def __init__(self, n_turbines: int, rated_power_w: float = 5e6, control_dt_s: float = 0.1) -> None:
        if int(n_turbines) != n_turbines or n_turbines < 1:
            raise ValueError(f"n_turbines: must be a positive integer, got {n_turbines}")
        self.n_turbines = int(n_turbines)
        self.rated_power_w = float(rated_power_w)
        self.control_dt_s = float(control_dt_s)
        self.farm_rated_power_w = self.n_turbines * self.rated_power_w
        n = self.n_turbines
        self.turbine_features = TURBINE_FEATURES
        self.farm_features = FARM_FEATURES
        self.size = len(TURBINE_FEATURES) * n + len(FARM_FEATURES)
        self.farm_offset = len(TURBINE_FEATURES) * n
        self._scales = {f.key: self._scale(f) for f in (*TURBINE_FEATURES, *FARM_FEATURES)}
        self.slices: dict[str, slice | int] = {}
        for k, f in enumerate(TURBINE_FEATURES):
            self.slices[f.key] = slice(k * n, (k + 1) * n)
        for k, f in enumerate(FARM_FEATURES):
            self.slices[f.key] = self.farm_offset + k
        low = np.concatenate([np.full(n, f.low) for f in TURBINE_FEATURES] + [[f.low for f in FARM_FEATURES]])
        high = np.concatenate([np.full(n, f.high) for f in TURBINE_FEATURES] + [[f.high for f in FARM_FEATURES]])
        self.low = low.astype(np.float32)
        self.high = high.astype(np.float32)
        inv = [np.full(n, 1.0 / self._scales[f.key]) for f in TURBINE_FEATURES]
        self.inv_scale = np.concatenate(inv + [[1.0 / self._scales[f.key] for f in FARM_FEATURES]])
        """(D,) factors from SI values to the observation: obs = value * inv_scale."""
        self._boolean = {f.key for f in (*TURBINE_FEATURES, *FARM_FEATURES) if f.boolean}

    def _scale(self, f: Feature) -> float:
        if f.scale == "rated":
            return self.rated_power_w
        if f.scale == "farm":
            return self.farm_rated_power_w
        return float(f.scale)

    @property
    def names(self) -> list[str]:
        """A name for every index: ``power_w[3]`` for turbine 3, ``farm_power_w`` for a farm feature."""
        out = [f"{f.key}[{i}]" for f in TURBINE_FEATURES for i in range(self.n_turbines)]
        return out + [f.key for f in FARM_FEATURES]

    def space(self) -> spaces.Box:
        """The Box observation space, float32, shape (D,)."""
        return spaces.Box(self.low.copy(), self.high.copy(), dtype=np.float32)

    def index(self, key: str, turbine: int | None = None) -> int:
        """Index of a feature in the flat vector (``turbine`` for per-turbine keys)."""
        s = self.slices[key]
        if isinstance(s, slice):
            if turbine is None or not 0 <= turbine < self.n_turbines:
                raise ValueError(f"turbine: {key} is per turbine, give 0 <= turbine < {self.n_turbines}, got {turbine}")
            return s.start + turbine
        return s

    def pack(self, turbine: tuple[np.ndarray, ...] | list[np.ndarray], farm: np.ndarray) -> np.ndarray:
        """Normalise raw SI values into a float32 observation (the one place that scales).

        ``turbine``: the 8 per-turbine arrays ``(..., N)`` in ``TURBINE_FEATURES`` order;
        ``farm``: ``(..., 8)`` in ``FARM_FEATURES`` order. Returns ``(..., D)``.
        """
        raw = np.concatenate((*turbine, farm), axis=-1)
        return np.multiply(raw, self.inv_scale, out=np.empty(raw.shape, np.float32), casting="same_kind")

    def encode(self, **values: Any) -> np.ndarray:
        """Normalise SI ``values`` (the decode keys) into a float32 observation.

        Per-turbine values are ``(..., N)``, farm values ``(...,)`` (all with the same leading
        shape); the result is ``(..., D)``. Missing keys raise KeyError, except
        ``farm_error_w`` which defaults to ``farm_reference_w - farm_power_w``.
        """
        if "farm_error_w" not in values:
            values["farm_error_w"] = np.subtract(values["farm_reference_w"], values["farm_power_w"])
        turbine = [np.asarray(values[f.key], dtype=float) for f in TURBINE_FEATURES]
        farm = np.stack([np.asarray(values[f.key], dtype=float) for f in FARM_FEATURES], axis=-1)
        lead = np.broadcast_shapes(farm.shape[:-1], *(t.shape[:-1] for t in turbine))
        turbine = [np.broadcast_to(t, (*lead, self.n_turbines)) for t in turbine]
        return self.pack(turbine, np.broadcast_to(farm, (*lead, len(FARM_FEATURES))))

    def decode(self, obs: Any) -> dict[str, np.ndarray]:
        """SI values of an observation ``(D,)`` or a batch ``(B, D)``."""
        o = np.asarray(obs)
        if o.shape[-1:] != (self.size,):
            raise ValueError(f"obs: expected a last axis of {self.size}, got shape {o.shape}")
        o = o.astype(np.float64)
        out: dict[str, np.ndarray] = {}
        for key, s in self.slices.items():
            v = o[..., s]
            if key in self._boolean:
                out[key] = v > 0.5
            else:
                out[key] = v * self._scales[key]
        return out

    def __repr__(self) -> str:
        return f"ObservationLayout(n_turbines={self.n_turbines}, size={self.size})"
