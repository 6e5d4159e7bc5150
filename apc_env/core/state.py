"""The dynamic state of a batch of farms: a few packed arrays with named views.

Per-turbine quantities live in three blocks of shape (F, B, N): ``ctl`` (the control-step
measurements and controller states), ``flags`` (booleans) and ``wake`` (the wake-clock
quantities), and the wake history in ``hist`` (2, L, B, N). Each quantity is a named view
(``state.power_w`` is ``state.ctl[CTL["power_w"]]``); assigning to a name writes into its
block. Few arrays keep a compiled kernel's call cheap (numba pays per argument).

Each control step writes the ``ctl`` and ``flags`` blocks anew (into a spare block that no
one else holds), so arrays read from one step keep their values after the next; the wake
blocks and the per-farm clocks advance in place.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

TRIP_TOL_S = 1e-6
"""A turbine trips in the step that starts at its trip time; the farm clock is a running sum of
control steps, so it is compared with this tolerance (0.1 s added 100 times is 9.999999999999998)."""

DERIVED = "derived"
"""Metadata key of a field rebuilt on demand from the others (a saved state leaves it out)."""

CTL_FIELDS = (
    "rotor_speed_rad_s", "gen_speed_filt_rad_s", "gen_torque_nm", "pitch_rad", "pitch_integral",
    "est_rotor_speed_rad_s", "est_integral_m_s", "wind_speed_est_m_s", "power_demand_w", "power_w",
    "thrust_n", "ct", "wind_speed_m_s", "available_power_w",
)
FLAG_FIELDS = ("saturated", "in_service")
WAKE_FIELDS = (
    "wind_factor_prev",  # rotor-effective wind / ambient at the last tick
    "wind_factor_next",  # ... at the next tick
    "wind_tick",  # rotor wind at the last wake tick
    "wind_rate",  # its change per control step until the next tick
    "ti_now",  # turbulence intensity at each rotor, for the current tick
    "ti_next",
    "wake_sigma_m_s",  # std of the wake-generated turbulence at each rotor
    "ambient_m_s",  # ambient speed at each rotor at reset
)
CTL = {name: k for k, name in enumerate(CTL_FIELDS)}
FLAG = {name: k for k, name in enumerate(FLAG_FIELDS)}
WAKE = {name: k for k, name in enumerate(WAKE_FIELDS)}


class _View:
    """A named row of a block: reading gives the (B, N) view, assigning copies into it."""

    def __init__(self, block: str, index: int) -> None:
        self.block, self.index = block, index

    def __get__(self, obj: Any, owner: type | None = None) -> np.ndarray:
        if obj is None:
            return self  # type: ignore[return-value]
        return getattr(obj, self.block)[self.index]

    def __set__(self, obj: Any, value: Any) -> None:
        getattr(obj, self.block)[self.index] = value


@dataclass(eq=False)
class FarmState:
    """The complete dynamic state of a batch of farms. Per-turbine arrays are (B, N).

    Named per-turbine quantities (``power_w``, ``thrust_n``, ``saturated``, ``in_service``,
    ``wind_factor_next``, ...) are views of the blocks; see the module docstring.
    """

    time_s: np.ndarray  # (B,)
    steps: np.ndarray  # (B,) control steps since reset
    ctl: np.ndarray  # (len(CTL_FIELDS), B, N) float64
    flags: np.ndarray  # (len(FLAG_FIELDS), B, N) bool
    wake: np.ndarray  # (len(WAKE_FIELDS), B, N) float64
    hist: np.ndarray  # (2, L, B, N) ring buffers of Ct and TI at the wake ticks (time-major)
    head: np.ndarray  # (B,) ring position of the newest sample
    conditions: Any  # FarmConditions
    stream_m: np.ndarray  # (B, N) streamwise position in the initial wind frame
    cross_m: np.ndarray  # (B, N) crosswind position in the initial wind frame
    trip_time_s: np.ndarray  # (B, N) time each turbine goes out of service (inf: never)
    aligned: bool  # all farms at the same phase of the wake clock (the common case)
    fluct: np.ndarray | None  # (B, lanes, S) float32 fluctuation series or None
    fluct_lane: np.ndarray | None  # (B, N) flat index b * lanes + lane
    fluct_offset_s: np.ndarray | None  # (B, N) time shift of each turbine into its series
    wake_xi: np.ndarray | None  # (S, B, N) float32 unit-std wake turbulence (time-major), or None
    geometry: Any = None  # WakeGeometry of fixed-direction farms (numpy path), built on demand
    wake_pairs: Any = field(default=None, repr=False, metadata={DERIVED: True})  # the compiled tick's pair
    # tables and the conditions and frame they were found for (kernels.KernelSet.wake_tick), built on demand
    spare: np.ndarray | None = field(default=None, repr=False)  # a ctl block to reuse
    spare_flags: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        # the compiled control step lays the blocks flat, so they are C-ordered from the start
        # (a no-op for the blocks reset and merging allocate; a state loaded from elsewhere may not be)
        for name in ("ctl", "flags", "wake"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name)))

    @property
    def hist_ct(self) -> np.ndarray:
        return self.hist[0]

    @property
    def hist_ti(self) -> np.ndarray:
        return self.hist[1]

    @property
    def has_trips(self) -> bool:
        return bool(np.isfinite(self.trip_time_s).any())

    @property
    def batch_shape(self) -> tuple[int, int]:
        return self.ctl.shape[1], self.ctl.shape[2]

    def nbytes(self) -> int:
        """Bytes held by the state's arrays and its conditions' (each buffer once), the shared tables excluded."""
        seen: dict[int, int] = {}
        values = list(self.__dict__.values()) + list(vars(self.conditions).values())
        if self.geometry is not None:
            values += list(vars(self.geometry).values())
        if self.wake_pairs is not None:
            values += list(self.wake_pairs[3])
        for value in values:
            if isinstance(value, np.ndarray):
                base = value if value.base is None else value.base
                if isinstance(base, np.ndarray):
                    seen[id(base)] = base.nbytes
        return sum(seen.values())

    def new_blocks(self) -> tuple[np.ndarray, np.ndarray]:
        """Blocks for the next control step's outputs: the spares if no one else holds them."""
        ctl, flags = self.spare, self.spare_flags
        # references: the attribute, the local name and getrefcount's argument
        if ctl is None or sys.getrefcount(ctl) > 3 or ctl.shape != self.ctl.shape or ctl.dtype != self.ctl.dtype:
            ctl = np.empty_like(self.ctl)
        if (flags is None or sys.getrefcount(flags) > 3 or flags.shape != self.flags.shape
                or flags.dtype != self.flags.dtype):  # a restored state's spares may be anything
            flags = np.empty_like(self.flags)
        return ctl, flags

    def commit_blocks(self, ctl: np.ndarray, flags: np.ndarray) -> None:
        """Make ``ctl``/``flags`` the current blocks; the old ones become the spares."""
        self.spare, self.ctl = self.ctl, ctl
        self.spare_flags, self.flags = self.flags, flags


for _name, _k in CTL.items():
    setattr(FarmState, _name, _View("ctl", _k))
for _name, _k in FLAG.items():
    setattr(FarmState, _name, _View("flags", _k))
for _name, _k in WAKE.items():
    setattr(FarmState, _name, _View("wake", _k))
