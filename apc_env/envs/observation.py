"""What the agent sees and how its actions map to set points: pure scaling, no physics.

:class:`ObservationLayout` packs measurements (SI units) into the flat float32 vector of the
single-agent env and unpacks it again, so that a controller can act from the observation
alone (``env.unwrapped.obs_layout.decode(obs)``). The layout is feature-major: feature k
of turbine i sits at index ``k * N + i``, then the farm features follow. Two versions:

- **v1** (``apc_env/WakedFarm-v1``): the v0 features, plus each turbine's in-service flag
  and the farm reference the *next* step's power is scored against
  (``farm_reference_next_w``): the set point the farm has received for the next sample.
- **v0** (``apc_env/WakedFarm-v0``): kept loadable for agents trained on it.

=====  =========================  ===========================  ===============  ===========  ===
index  feature                    decode key (SI)              normalisation    bounds       in
=====  =========================  ===========================  ===============  ===========  ===
0N+i   electrical power           ``power_w``                  / P_rated        [0, 10]      v0
1N+i   power demand (applied)     ``power_demand_w``           / P_rated        [0, 1]       v0
2N+i   rotor thrust               ``thrust_n``                 / 1e6 N          [-10, 10]    v0
3N+i   rotor speed                ``rotor_speed_rad_s``        / rated          [0, 10]      v0
4N+i   blade pitch                ``pitch_rad``                / 30 deg         [0, 3]       v0
5N+i   estimated wind speed       ``wind_speed_est_m_s``       / 25 m/s         [-10, 10]    v0
6N+i   available power            ``available_power_w``        / P_rated        [-10, 1]     v0
7N+i   saturated flag             ``saturated`` (bool)         0 or 1           [0, 1]       v0
8N+i   in service flag            ``in_service`` (bool)        0 or 1           [0, 1]       v1
F+0    farm reference now         ``farm_reference_w``         / (N P_rated)    [0, 1]       v0
F+1    farm power                 ``farm_power_w``             / (N P_rated)    [0, 10]      v0
F+2    farm error, ref - power    ``farm_error_w``             / (N P_rated)    [-10, 10]    v0
F+3    reference 1 step ago       ``reference_lag1_w``         / (N P_rated)    [0, 1]       v0
F+4    reference 10 steps ago     ``reference_lag10_w``        / (N P_rated)    [0, 1]       v0
F+5    reference 50 steps ago     ``reference_lag50_w``        / (N P_rated)    [0, 1]       v0
F+6    time / episode length      ``time_fraction``            --               [0, 1]       v0
F+7    signal started flag        ``signal_started`` (bool)    0 or 1           [0, 1]       v0
F+8    reference at the next step ``farm_reference_next_w``    / (N P_rated)    [0, 1]       v1
=====  =========================  ===========================  ===============  ===========  ===

F is the offset of the farm features: 8 N in v0, 9 N in v1. Bounds are physical where the
quantity is bounded (demands and references are clipped to rated, pitch to 0..90 deg,
available power to rated) and generous (+-10) where it is not in principle; they never
clip the observation. Reference lags before the episode start repeat the reference at
t = 0; the next reference at the episode's last step repeats the last.

``privileged=True`` (v1 only) appends, per turbine, what a real farm controller cannot
measure: the true rotor-effective wind, the rotor speed without SCADA delay or noise, the
generator-speed filter state of the turbine's own torque controller and its generator
torque. It exists for the privileged reference
controller (``baselines.oracle``), which is ranked apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from apc_env.core import SimParams

__all__ = [
    "FARM_FEATURES",
    "FARM_FEATURES_V1",
    "OBS_VERSIONS",
    "PRIVILEGED_FEATURES",
    "PRIVILEGED_STATE_FIELDS",
    "TURBINE_FEATURES",
    "TURBINE_FEATURES_V1",
    "TURBINE_INFO_FOR_OBS",
    "Feature",
    "ObservationLayout",
    "action_to_demand",
    "demand_to_action",
]

_TURBINE = SimParams().turbine
_CONTROLLER = SimParams().controller
RATED_ROTOR_SPEED_RAD_S = _TURBINE.rated_rotor_speed_rpm * np.pi / 30.0
"""Normalisation of the rotor speed: the turbine's rated rotor speed in rad/s."""
OBS_VERSIONS = (0, 1)
"""Observation versions: v0 and v1 (see the module docstring)."""


@dataclass(frozen=True)
class Feature:
    """One observation feature: decode key, scale (obs = value / scale), bounds, unit, and for a per-turbine
    feature its ``source``: the core state field it shows (:class:`~apc_env.core.FarmState`; the key's own
    name unless given; the SCADA delays and noises the measured ones)."""

    key: str
    scale: str | float  # a float, or the name of a layout attribute (rated or farm power)
    low: float
    high: float
    unit: str
    boolean: bool = False
    source: str = ""

    def __post_init__(self) -> None:
        if not self.source:
            object.__setattr__(self, "source", self.key)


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
"""Per-turbine features of v0, in observation order (feature-major: index k * N + i)."""
TURBINE_FEATURES_V1: tuple[Feature, ...] = TURBINE_FEATURES + (Feature("in_service", 1.0, 0.0, 1.0, "-", boolean=True),)
"""Per-turbine features of v1."""
PRIVILEGED_FEATURES: tuple[Feature, ...] = (
    Feature("wind_speed_m_s", 25.0, 0.0, 10.0, "m/s"),
    Feature("rotor_speed_exact_rad_s", RATED_ROTOR_SPEED_RAD_S, 0.0, 10.0, "rad/s", source="rotor_speed_rad_s"),
    Feature("gen_speed_filt_rad_s", _TURBINE.gearbox_ratio * RATED_ROTOR_SPEED_RAD_S, 0.0, 10.0, "rad/s"),
    Feature("gen_torque_nm", _CONTROLLER.max_torque_nm, 0.0, 10.0, "N m"),
)
"""Per-turbine features of the privileged observation, after the v1 turbine features."""
TURBINE_INFO_FOR_OBS: tuple[str, ...] = tuple(f.source for f in TURBINE_FEATURES)
"""The core state fields behind the v0 per-turbine features, in order: what the SCADA measures."""
PRIVILEGED_STATE_FIELDS: tuple[str, ...] = tuple(f.source for f in PRIVILEGED_FEATURES)
"""The core state fields behind the privileged features, in order (exact: no SCADA)."""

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
"""Farm features of v0 in observation order, after the turbine features."""
FARM_FEATURES_V1: tuple[Feature, ...] = FARM_FEATURES + (Feature("farm_reference_next_w", "farm", 0.0, 1.0, "W"),)
"""Farm features of v1."""

REFERENCE_LAGS: tuple[int, ...] = (1, 10, 50)
"""Control steps of the three lagged references (``reference_lag{k}_w``)."""


def demand_to_action(demand_w: Any, rated_power_w: float = _TURBINE.rated_power_w) -> np.ndarray:
    """The action in [-1, 1] that asks for ``demand_w`` (W): a = 2 demand / P_rated - 1."""
    return (2.0 / rated_power_w) * np.asarray(demand_w, dtype=float) - 1.0


def check_action(action: Any, shape: tuple[int, ...], name: str = "action") -> np.ndarray:
    """``action`` as float64 of ``shape``: the one check every env (single, vector, PettingZoo) runs.

    ValueError, naming ``name``, for anything but real numbers (bool, complex, strings, objects),
    a wrong shape, NaN or inf. Finite values outside [-1, 1] pass (:func:`action_to_demand` clips).
    """
    a = check_action_form(action, shape, name).astype(np.float64, copy=False)
    if not np.isfinite(a).all():
        raise non_finite_error(name)
    return a


def non_finite_error(name: str = "action") -> ValueError:
    """The error for an action ``name`` with a NaN or inf in it: the one wording of every env."""
    return ValueError(f"{name} contains NaN or inf")


def check_action_form(action: Any, shape: tuple[int, ...], name: str = "action") -> np.ndarray:
    """``action`` as an array of real numbers of ``shape`` (:func:`check_action` without the
    finiteness test, for a caller that tests it in its own pass over the values)."""
    a = np.asarray(action)
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{name}: expected real numbers in [-1, 1], got dtype {a.dtype}")
    if a.shape != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)}, got {a.shape}")
    return a


def action_to_demand(action: Any, rated_power_w: float = _TURBINE.rated_power_w) -> np.ndarray:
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

    def __init__(
        self,
        n_turbines: int,
        rated_power_w: float = _TURBINE.rated_power_w,
        control_dt_s: float = 0.1,
        version: int = 1,
        privileged: bool = False,
    ) -> None:
        if int(n_turbines) != n_turbines or n_turbines < 1:
            raise ValueError(f"n_turbines: must be a positive integer, got {n_turbines}")
        if version not in OBS_VERSIONS:
            raise ValueError(f"version: the observation has versions {OBS_VERSIONS}, got {version!r}")
        if privileged and version < 1:
            raise ValueError("privileged: needs observation version 1")
        self.n_turbines = int(n_turbines)
        self.rated_power_w = float(rated_power_w)
        self.control_dt_s = float(control_dt_s)
        self.version = int(version)
        self.privileged = bool(privileged)
        self.farm_rated_power_w = self.n_turbines * self.rated_power_w
        n = self.n_turbines
        turbine = TURBINE_FEATURES if version == 0 else TURBINE_FEATURES_V1
        self.turbine_features = turbine + (PRIVILEGED_FEATURES if privileged else ())
        self.farm_features = FARM_FEATURES if version == 0 else FARM_FEATURES_V1
        features = (*self.turbine_features, *self.farm_features)
        self.size = len(self.turbine_features) * n + len(self.farm_features)
        self.farm_offset = len(self.turbine_features) * n
        self._scales = {f.key: self._scale(f) for f in features}
        self.slices: dict[str, slice | int] = {}
        for k, f in enumerate(self.turbine_features):
            self.slices[f.key] = slice(k * n, (k + 1) * n)
        for k, f in enumerate(self.farm_features):
            self.slices[f.key] = self.farm_offset + k
        per_turbine = [np.full(n, f.low) for f in self.turbine_features]
        self.low = np.concatenate(per_turbine + [[f.low for f in self.farm_features]]).astype(np.float32)
        per_turbine = [np.full(n, f.high) for f in self.turbine_features]
        self.high = np.concatenate(per_turbine + [[f.high for f in self.farm_features]]).astype(np.float32)
        inv = [np.full(n, 1.0 / self._scales[f.key]) for f in self.turbine_features]
        self.inv_scale = np.concatenate(inv + [[1.0 / self._scales[f.key] for f in self.farm_features]])
        """(D,) factors from SI values to the observation: obs = value * inv_scale."""
        self._boolean = {f.key for f in features if f.boolean}
        scale = [np.full(n, self._scales[f.key]) for f in self.turbine_features]
        self._scale_vector = np.concatenate(scale + [[self._scales[f.key] for f in self.farm_features]])
        """(D,) factors from the observation back to SI values (``decode``)."""
        self._decode_plan = tuple((key, s, key in self._boolean) for key, s in self.slices.items())
        """``decode``'s (key, slice or index, boolean) of every feature, in the layout's order."""

    def _scale(self, f: Feature) -> float:
        if f.scale == "rated":
            return self.rated_power_w
        if f.scale == "farm":
            return self.farm_rated_power_w
        return float(f.scale)

    @property
    def names(self) -> list[str]:
        """A name for every index: ``power_w[3]`` for turbine 3, ``farm_power_w`` for a farm feature."""
        out = [f"{f.key}[{i}]" for f in self.turbine_features for i in range(self.n_turbines)]
        return out + [f.key for f in self.farm_features]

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

        ``turbine``: the per-turbine arrays ``(..., N)`` in ``turbine_features`` order;
        ``farm``: ``(..., F)`` in ``farm_features`` order. Returns ``(..., D)``.
        """
        raw = np.concatenate((*turbine, farm), axis=-1)
        return np.multiply(raw, self.inv_scale, out=np.empty(raw.shape, np.float32), casting="same_kind")

    def encode(self, **values: Any) -> np.ndarray:
        """Normalise SI ``values`` (the decode keys) into a float32 observation.

        Per-turbine values are ``(..., N)``, farm values ``(...,)`` (all with the same leading
        shape); the result is ``(..., D)``. Missing keys raise KeyError, except three with
        defaults: ``farm_error_w`` (reference minus power), ``farm_reference_next_w`` (the
        reference now) and ``in_service`` (every turbine in service).
        """
        if "farm_error_w" not in values:
            values["farm_error_w"] = np.subtract(values["farm_reference_w"], values["farm_power_w"])
        values.setdefault("farm_reference_next_w", values["farm_reference_w"])
        values.setdefault("in_service", np.ones(self.n_turbines))
        turbine = [np.asarray(values[f.key], dtype=float) for f in self.turbine_features]
        farm = np.stack([np.asarray(values[f.key], dtype=float) for f in self.farm_features], axis=-1)
        lead = np.broadcast_shapes(farm.shape[:-1], *(t.shape[:-1] for t in turbine))
        turbine = [np.broadcast_to(t, (*lead, self.n_turbines)) for t in turbine]
        return self.pack(turbine, np.broadcast_to(farm, (*lead, len(self.farm_features))))

    def decode(self, obs: Any) -> dict[str, np.ndarray]:
        """SI values of an observation ``(D,)`` or a batch ``(B, D)``."""
        o = np.asarray(obs)
        if o.shape[-1:] != (self.size,):
            raise ValueError(f"obs: expected a last axis of {self.size}, got shape {o.shape}")
        si = o * self._scale_vector  # float64: one pass for every feature (a boolean's scale is 1)
        flags = si > 0.5  # one comparison for the boolean features, read as views
        return {key: (flags if boolean else si)[..., s] for key, s, boolean in self._decode_plan}

    def __repr__(self) -> str:
        extra = ", privileged=True" if self.privileged else ""
        return f"ObservationLayout(n_turbines={self.n_turbines}, size={self.size}, version={self.version}{extra})"
