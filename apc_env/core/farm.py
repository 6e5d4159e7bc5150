"""The batched farm simulator: B farms of N turbines step together in one call.

Two clocks. The *control step* (``control_dt_s``, the paper's T_s = 0.1 s) is when a farm
controller sets the power demands and reads measurements. Inside it the rotor, the torque
and pitch controllers integrate over ``n_substeps`` physics substeps. The dynamic wake
updates on a slower *wake clock* (``wake_dt_s``): every tick it stores each turbine's thrust
coefficient and turbulence intensity in a history, and computes every downstream rotor's
wind for the *next* tick from the upstream states at ``t - dx / U_adv`` (the time the air
now arriving left the upstream rotor); between ticks the rotor wind is interpolated
linearly. Advection delays of 5 D at ~12 m/s are ~50 s, far longer than the tick, so this
look-ahead is exact to the interpolation.

This module only orchestrates the clocks: the laws are in :mod:`.controller`,
:mod:`.turbine`, :mod:`.estimator`, :mod:`.wake` and :mod:`.inflow`; each clock runs either
the compiled kernels (:mod:`.kernels`, ``SimParams.backend = "numba"``, the default) or the
numpy reference (:mod:`.step_numpy`, imported by ``backend="numpy"`` only). A reset runs the same
backend: the compiled steady solver and rotor wind, or numpy's; the steady wake field it settles
in is numpy's under both (:meth:`FarmModel._settle`). Arrays carry a leading batch axis B; ``reset``
builds a state at the steady state of the initial demands (wakes included); ``step``
advances it in place (see :mod:`.state` for which arrays are new each step).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .controller import ControllerParams, PitchLaw, TorqueCurve
from .estimator import EstimatorLaw, EstimatorParams, available_power_w
from .inflow import InflowParams, kaimal_batch, lanes, wind_frame
from .state import CTL_FIELDS, FLAG_FIELDS, WAKE_FIELDS, FarmState
from .steady import parked_operating_point, steady_operating_point
from .threads import AUTO
from .turbine import AeroTable, TurbineParams, load_aero_table
from .wake import WakeParams
from .wake import turbulence as crespo
from .wake.geometry import WakeGeometry, history_length, lag_ticks, rotor_points
from .wake.geometry import static_geometry as _static_pairs
from .wake.superposition import rotor_wind
from .wake.turbulence import wake_turbulence_sigma_m_s

BACKENDS = ("numba", "numpy")


@dataclass(frozen=True)
class SimParams:
    """Everything that is the same for all farms of a batch: models, constants, clocks, backend.

    ``backend``: ``"numba"`` (compiled kernels, the default) or ``"numpy"`` (the readable
    reference the kernels are tested against). ``num_threads``: how many of numba's threads
    the compiled kernels (and the env's compiled adapters) split the farms of a batch over:
    ``"auto"`` (the default) runs threads only while the other processes of the machine leave the
    cores free (Linux's /proc/stat, read every tenth of a second) and the timed calls show that
    threads pay, never on a batch under 128 farms (:mod:`.threads` has the rule); 1 runs serial,
    a larger number fixes the count. Threads pay only where cores are free: each step's parallel
    loop ends at a barrier, and on a machine busy with other work a descheduled thread holds it
    up, so a fixed count above 1 is for a machine you have to yourself. ``"auto"`` ran 1.2-1.5 x
    serial on idle cores and made no threaded call beside busy ones (docs/speed.md has the figures). At most numba's pool size
    (``NUMBA_NUM_THREADS``, all cores by default). A batch of fewer farms than threads, a forked
    child and a second Python thread run serial (numba's threads are not fork-safe). Threads
    never change a bit: farms are independent.
    """

    turbine: TurbineParams = field(default_factory=TurbineParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    wake: WakeParams = field(default_factory=WakeParams)
    inflow: InflowParams = field(default_factory=InflowParams)
    control_dt_s: float = 0.1
    n_substeps: int = 1
    wake_dt_s: float = 1.0
    backend: str = "numba"
    num_threads: int | str = AUTO

    def __post_init__(self) -> None:
        if not (np.isfinite(self.control_dt_s) and self.control_dt_s > 0):
            raise ValueError(f"control_dt_s: must be positive, got {self.control_dt_s}")
        if int(self.n_substeps) != self.n_substeps or self.n_substeps < 1:
            raise ValueError(f"n_substeps: must be a positive integer, got {self.n_substeps}")
        ratio = self.wake_dt_s / self.control_dt_s
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"wake_dt_s: must be a whole multiple of control_dt_s ({self.control_dt_s}), got {self.wake_dt_s}"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"backend: must be one of {BACKENDS}, got {self.backend!r}")
        if self.num_threads != AUTO:
            n = self.num_threads
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
                raise ValueError(f"num_threads: must be 'auto' or a whole number >= 1 (1: serial), got {n!r}")
            if n > 1 and self.backend != "numba":
                raise ValueError(f"num_threads: the {self.backend} backend runs serial; threads need backend='numba'")

    @property
    def physics_dt_s(self) -> float:
        return self.control_dt_s / self.n_substeps

    @property
    def steps_per_wake_tick(self) -> int:
        return int(round(self.wake_dt_s / self.control_dt_s))


_CONDITION_ARRAYS = ("turbine_xy_m", "wind_speed_m_s", "wind_direction_deg", "turbulence_intensity",
                     "fluctuation_intensity", "direction_times_s", "direction_deg", "trip_time_s")


CONDITION_RANGES: dict[str, tuple[float, float]] = {
    "wind_speed_m_s": (3.0, 25.0),  # cut-in to cut-out, and the range of the Cp/Ct table
    "wind_direction_deg": (0.0, 360.0),  # meteorological, at t = 0; 360 excluded (CONDITION_OPEN_ABOVE)
    "turbulence_intensity": (0.0, 0.5),
    "fluctuation_intensity": (0.0, 0.5),
}
"""The ranges the core accepts for each farm's ambient conditions (the one owner: scenarios check against these).

The wind direction at the start is an angle in [0, 360): one spelling per direction (so one wind has one
scenario hash), as met masts and FLORIS write it. Only a turning direction's unwrapped profile
(``direction_deg``: 350 to 370 turns through north) leaves it, by at most a turn either way."""
CONDITION_OPEN_ABOVE: frozenset[str] = frozenset({"wind_direction_deg"})
"""The conditions whose upper bound is excluded (a direction of 360 deg is written 0)."""


@dataclass(frozen=True)
class FarmConditions:
    """Per-farm inputs of a batch: layout, ambient wind and events, each with a leading axis B.

    Optional, off by default (None) and free when off:

    - ``direction_times_s``, ``direction_deg`` (B, K): a wind direction that changes within
      the episode, piecewise linear between breakpoints (constant outside them; pad a batch
      to a common K by repeating a farm's last breakpoint). Its value at t = 0 must equal
      ``wind_direction_deg``. Degrees are not wrapped: 350 to 370 turns through north.
    - ``trip_time_s`` (B, N): when each turbine goes out of service (breaker opens), inf for
      never; 0 means out for the whole episode.

    ``turning`` (B,), derived: the farms whose direction profile is not flat. Only they take
    the wake geometry of a changing direction; a farm with a flat profile (one padded in a
    batch with turning farms) keeps its initial frame, so that it runs as it would alone.
    """

    turbine_xy_m: np.ndarray  # (B, N, 2), x east, y north
    wind_speed_m_s: np.ndarray  # (B,)
    wind_direction_deg: np.ndarray  # (B,), meteorological: 270 blows from the west; at t = 0
    turbulence_intensity: np.ndarray  # (B,), ambient, wake-expansion input
    fluctuation_intensity: np.ndarray  # (B,), std of seeded longitudinal fluctuations / mean
    direction_times_s: np.ndarray | None = None  # (B, K) breakpoint times, non-decreasing
    direction_deg: np.ndarray | None = None  # (B, K) directions at the breakpoints
    trip_time_s: np.ndarray | None = None  # (B, N) out of service from this time on

    def __post_init__(self) -> None:
        xy = np.asarray(self.turbine_xy_m, dtype=float)
        if xy.ndim != 3 or xy.shape[-1] != 2 or xy.shape[1] < 1:
            raise ValueError(f"turbine_xy_m: expected shape (B, N, 2), got {xy.shape}")
        b, nt = xy.shape[:2]
        object.__setattr__(self, "turbine_xy_m", xy)
        for name, (lo, hi) in CONDITION_RANGES.items():
            v = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (b,)).copy()
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{name}: must be finite, got {v}")
            open_above = name in CONDITION_OPEN_ABOVE
            if np.any(v < lo) or np.any(v >= hi if open_above else v > hi):
                raise ValueError(f"{name}: must lie in [{lo}, {hi}{')' if open_above else ']'}, got {v}")
            object.__setattr__(self, name, v)
        if not np.all(np.isfinite(xy)):
            raise ValueError("turbine_xy_m: must be finite")
        d = np.linalg.norm(xy[:, :, None, :] - xy[:, None, :, :], axis=-1)
        d[:, np.arange(nt), np.arange(nt)] = np.inf
        if np.any(d < 1.0):
            raise ValueError("turbine_xy_m: two turbines of a farm are closer than 1 m")
        self._check_direction_profile(b)
        turning = np.zeros(b, dtype=bool)
        if self.direction_deg is not None:
            turning = np.any(self.direction_deg != self.direction_deg[:, :1], axis=1)
        object.__setattr__(self, "turning", turning)
        if self.trip_time_s is not None:
            trip = np.broadcast_to(np.asarray(self.trip_time_s, dtype=float), (b, nt)).copy()
            if np.isnan(trip).any() or (trip < 0).any():
                raise ValueError("trip_time_s: must be >= 0 (inf: never out of service), got NaN or a negative time")
            object.__setattr__(self, "trip_time_s", None if np.isinf(trip).all() else trip)

    def _check_direction_profile(self, b: int) -> None:
        times, dirs = self.direction_times_s, self.direction_deg
        if times is None and dirs is None:
            return
        if times is None or dirs is None:
            raise ValueError("direction_times_s and direction_deg: give both or neither")
        times = np.asarray(times, dtype=float)
        dirs = np.asarray(dirs, dtype=float)
        if times.ndim == 1:
            times, dirs = np.broadcast_to(times, (b, times.size)), np.broadcast_to(dirs, (b, dirs.size))
        if times.shape != dirs.shape or times.ndim != 2 or times.shape[0] != b or times.shape[1] < 1:
            raise ValueError(f"direction_times_s, direction_deg: expected equal shapes (B={b}, K), got {times.shape} and {dirs.shape}")
        if not (np.isfinite(times).all() and np.isfinite(dirs).all()):
            raise ValueError("direction_times_s, direction_deg: must be finite")
        if (np.diff(times, axis=1) < 0).any():
            raise ValueError("direction_times_s: breakpoint times must be non-decreasing")
        if (dirs < -360.0).any() or (dirs > 720.0).any():
            raise ValueError("direction_deg: must lie in [-360, 720]")
        from .inflow import direction_at_deg

        at0 = direction_at_deg(times, dirs, np.zeros(b))
        if not np.allclose(at0, self.wind_direction_deg, rtol=0.0, atol=1e-9):
            raise ValueError(
                f"direction_deg: the profile gives {at0} deg at t = 0 but wind_direction_deg is "
                f"{self.wind_direction_deg}: make them equal"
            )
        object.__setattr__(self, "direction_times_s", np.ascontiguousarray(times))
        object.__setattr__(self, "direction_deg", np.ascontiguousarray(dirs))

    @property
    def batch_size(self) -> int:
        return self.turbine_xy_m.shape[0]

    @property
    def n_turbines(self) -> int:
        return self.turbine_xy_m.shape[1]

    def select(self, idx: np.ndarray) -> "FarmConditions":
        """The conditions of a subset of farms."""
        return FarmConditions(*(None if getattr(self, f) is None else getattr(self, f)[idx] for f in _CONDITION_ARRAYS))

    def padded_profile(self, n_breaks: int) -> tuple[np.ndarray, np.ndarray]:
        """The direction profile with ``n_breaks`` breakpoints (a fixed direction if there is none)."""
        b = self.batch_size
        if self.direction_times_s is None:
            times, dirs = np.zeros((b, 1)), self.wind_direction_deg[:, None].copy()
        else:
            times, dirs = self.direction_times_s, self.direction_deg
        extra = n_breaks - times.shape[1]
        return (np.pad(times, ((0, 0), (0, extra)), mode="edge"), np.pad(dirs, ((0, 0), (0, extra)), mode="edge"))

    def trips(self) -> np.ndarray:
        """(B, N) trip times, inf where a turbine stays in service."""
        if self.trip_time_s is None:
            return np.full((self.batch_size, self.n_turbines), np.inf)
        return self.trip_time_s


def merge_conditions(old: FarmConditions, idx: np.ndarray, new: FarmConditions) -> FarmConditions:
    """``old`` with the farms ``idx`` replaced by ``new``'s (optional inputs padded as needed)."""
    arrays = {f: np.array(getattr(old, f), copy=True) for f in _CONDITION_ARRAYS[:5]}
    for f in _CONDITION_ARRAYS[:5]:
        arrays[f][idx] = getattr(new, f)
    if old.direction_times_s is not None or new.direction_times_s is not None:
        k = max(1 if c.direction_times_s is None else c.direction_times_s.shape[1] for c in (old, new))
        times, dirs = old.padded_profile(k)
        times, dirs = times.copy(), dirs.copy()
        times[idx], dirs[idx] = new.padded_profile(k)
        arrays["direction_times_s"], arrays["direction_deg"] = times, dirs
    if old.trip_time_s is not None or new.trip_time_s is not None:
        trip = old.trips().copy()
        trip[idx] = new.trips()
        arrays["trip_time_s"] = trip
    return FarmConditions(**arrays)


def _durations(duration_s: float | np.ndarray, batch: int) -> np.ndarray:
    """Episode lengths (s) as one per farm (B,), checked."""
    out = np.asarray(duration_s, dtype=float)
    if out.ndim == 0:
        out = np.full(batch, float(out))
    if out.shape != (batch,):
        raise ValueError(f"duration_s: expected one value or one per farm ({batch}), got shape {out.shape}")
    if not np.all(np.isfinite(out) & (out > 0)):
        raise ValueError("duration_s: must be finite and positive")
    return out


def grid_layout(rows: int, cols: int, spacing_d: float, diameter_m: float = 126.0) -> np.ndarray:
    """(N, 2) positions of a rows x cols grid, turbine i in row i // cols, column i % cols.

    Rows are stacked eastwards, so with wind from 270 deg row 0 faces the free stream.
    """
    if rows < 1 or cols < 1:
        raise ValueError(f"rows and cols: must be at least 1, got {rows} x {cols}")
    if not (np.isfinite(spacing_d) and spacing_d > 0):
        raise ValueError(f"spacing_d: must be positive, got {spacing_d}")
    r, c = np.divmod(np.arange(rows * cols), cols)
    return np.stack([r, c], axis=-1).astype(float) * spacing_d * diameter_m


class FarmModel:
    """Loads the tables once and binds the models of :class:`SimParams` for stepping."""

    def __init__(self, sim: SimParams | None = None) -> None:
        self.sim = sim = sim or SimParams()
        t, c = sim.turbine, sim.controller
        self.table: AeroTable = load_aero_table()
        self.curve = TorqueCurve.from_params(c)
        self.pitch_law = PitchLaw.from_params(c, sim.physics_dt_s)
        self.estimator_law = EstimatorLaw.build(t, self.table, sim.estimator, sim.control_dt_s)
        self.wake_model = sim.wake.model
        self.wake_constants = self.wake_model.constants(sim.wake)
        self.crespo = crespo.constants(sim.wake)
        self.points = rotor_points(sim.wake, t.rotor_radius_m)
        self.diameter_m = 2.0 * t.rotor_radius_m
        dt = sim.physics_dt_s
        self.filter_alpha = c.speed_filter_alpha(dt)
        self.torque_step = c.max_torque_rate_nm_s * dt
        self.q_coef = 0.5 * t.air_density_kg_m3 * t.rotor_area_m2
        self.dt_over_j = dt / t.drivetrain_inertia_kg_m2
        self.steps_per_tick = sim.steps_per_wake_tick
        self.compiled_control = sim.backend == "numba"
        if self.compiled_control:
            from . import kernels

            self._kernels = kernels.KernelSet(self)
        else:
            from . import step_numpy

            self._numpy = step_numpy

    # ------------------------------------------------------------------ stepping
    def step(self, state: FarmState, power_demand_w: np.ndarray) -> FarmState:
        """Advance every farm by one control step with the given (B, N) power demands (W).

        Demands are clipped to [0, rated power]: a turbine cannot be asked for more.
        """
        demand = power_demand_w
        if type(demand) is not np.ndarray or demand.dtype != np.float64:
            demand = np.asarray(power_demand_w, dtype=float)
        if demand.shape != state.ctl.shape[1:]:
            raise ValueError(f"power_demand_w: expected shape {state.ctl.shape[1:]}, got {demand.shape}")
        k = self.steps_per_tick
        if self.compiled_control:
            status = self._kernels.control_step(state, demand)  # checks the demands before it steps
            if status < 0:
                raise ValueError("power_demand_w: contains NaN or inf")
            first_due = status == 1
        else:
            if not np.isfinite(np.add.reduce(demand, axis=None)):  # any NaN or inf makes the sum non-finite
                raise ValueError("power_demand_w: contains NaN or inf")
            self._numpy.control_step(self, state, np.minimum(np.maximum(demand, 0.0), self.sim.turbine.rated_power_w))
            first_due = int(state.steps[0]) % k == 0
        if state.aligned:
            if first_due:
                self._wake_tick(state, None)
        else:
            due = state.steps % k == 0
            if due.any():
                self._wake_tick(state, None if due.all() else due)
        return state

    def _wake_tick(self, state: FarmState, mask: np.ndarray | None) -> None:
        if self.compiled_control:
            self._kernels.wake_tick(state, mask)
        else:
            self._numpy.wake_tick(self, state, mask)

    @property
    def thread_chooser(self) -> Any:
        """The :class:`~.threads.ThreadChooser` of the compiled kernels (None for the numpy backend)."""
        return self._kernels.chooser if self.compiled_control else None

    def run_kernel(self, family: str, n_farms: int, serial: Callable[..., Any], parallel: Callable[..., Any],
                   *args: Any, tasks: bool = True) -> Any:
        """A compiled kernel over ``n_farms`` farms, serial or on threads as this model's
        :class:`~.threads.ThreadChooser` says (``SimParams.num_threads``): the one way the env's compiled
        adapters run their kernels, so that they follow the core's threads."""
        if not self.compiled_control:
            return serial(*args)
        return self._kernels.chooser.run(family, n_farms, serial, parallel, *args, tasks=tasks)

    def static_geometry(self, state: FarmState) -> WakeGeometry:
        """The wake pairs of every farm along its initial direction: the steady wake a reset settles in, and
        the numpy path's pairs of the farms whose direction is fixed."""
        u_adv = self.sim.wake.advection_factor * state.conditions.wind_speed_m_s
        return _static_pairs(self.wake_model, self.wake_constants, state.stream_m, state.cross_m, u_adv,
                             state.conditions.turbulence_intensity, self.points, self.sim.wake_dt_s, self.diameter_m)

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        cond: FarmConditions,
        power_demand_w: np.ndarray,
        rngs: list[np.random.Generator] | None = None,
        duration_s: float | np.ndarray = 1000.0,
    ) -> FarmState:
        """A new state at the steady state of the given demands, wakes included.

        ``rngs`` gives one generator per farm (used only for inflow fluctuations and wake
        turbulence), so that farm b of a batch draws exactly what a single farm with the
        same generator draws. ``duration_s``: the episode length the random series must
        cover, one for all farms or one per farm (B,): each farm draws the series of its own
        length, as alone. A turbine already out of service at t = 0 starts parked.
        """
        bsz, nt = cond.batch_size, cond.n_turbines
        demand = np.asarray(power_demand_w, dtype=float)
        if demand.shape != (bsz, nt):
            raise ValueError(f"power_demand_w: expected shape {(bsz, nt)}, got {demand.shape}")
        if not np.isfinite(demand).all():
            raise ValueError("power_demand_w: contains NaN or inf")
        demand = np.clip(demand, 0.0, self.sim.turbine.rated_power_w)
        duration_s = _durations(duration_s, bsz)
        if self.compiled_control:
            self._kernels.chooser.restart()  # new arrays: their first threaded calls are not judged
        stream, cross = wind_frame(cond.turbine_xy_m, cond.wind_direction_deg)
        length = history_length(self.max_lag_ticks(cond, stream))
        fluct, lane_idx, offset = self._fluctuations(cond, rngs, duration_s, stream, cross)
        state = FarmState(
            time_s=np.zeros(bsz), steps=np.zeros(bsz, dtype=np.int64),
            ctl=np.zeros((len(CTL_FIELDS), bsz, nt)), flags=np.zeros((len(FLAG_FIELDS), bsz, nt), dtype=bool),
            wake=np.zeros((len(WAKE_FIELDS), bsz, nt)), hist=np.zeros((2, length, bsz, nt)),
            head=np.zeros(bsz, dtype=np.int64), conditions=cond, stream_m=stream, cross_m=cross,
            trip_time_s=cond.trips().copy(), aligned=True,
            fluct=fluct, fluct_lane=lane_idx, fluct_offset_s=offset, wake_xi=None,
        )
        state.geometry = self.static_geometry(state)
        may_wake = state.geometry.up.size > 0 or cond.direction_times_s is not None
        state.wake_xi = self._wake_turbulence(cond, rngs, duration_s) if may_wake else None
        state.power_demand_w = demand
        state.wind_factor_prev = 1.0
        state.wind_factor_next = 1.0
        state.ti_now = cond.turbulence_intensity[:, None]
        state.ti_next = cond.turbulence_intensity[:, None]
        if self.compiled_control:
            state.ambient_m_s = self._kernels.reset_ambient(state)
            self._settle(state, demand)
            self._kernels.reset_tick_wind(state)
            state.geometry = None  # the kernels find the pairs themselves; free the lists
        else:
            state.ambient_m_s = self._numpy.ambient(self, state, slice(None), state.time_s)
            self._settle(state, demand)
            self._numpy.next_tick_wind(self, state, slice(None), first=True)
        return state

    def max_lag_ticks(self, cond: FarmConditions, stream_m: np.ndarray) -> float:
        """The longest advection delay (in wake ticks, minus the look-ahead) the batch can read.

        With a fixed direction: over the pairs downstream of each other; with a changing
        direction: over every pair, whatever its direction.
        """
        u_adv = self.sim.wake.advection_factor * cond.wind_speed_m_s
        if cond.direction_times_s is None:
            dx = (stream_m.max(axis=1) - stream_m.min(axis=1))
        else:
            xy = cond.turbine_xy_m
            dx = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1).max(axis=(1, 2))
        return float(np.max(lag_ticks(dx, u_adv, self.sim.wake_dt_s), initial=0.0))

    def _settle(self, state: FarmState, demand: np.ndarray) -> None:
        """Put every turbine at the steady state of its demand in the steady wake field."""
        geo = state.geometry
        cond = state.conditions
        shape = demand.shape
        out = state.trip_time_s <= 0.0
        fac = np.ones(shape)
        ti = state.ti_now.copy()
        for _ in range(shape[1] + 1):
            op = self._operating_point(state.ambient_m_s * fac, demand, out)
            # steady wake: every history sample equals the present
            ct_up = op["ct"].reshape(-1)[geo.up]
            ti_up = ti.reshape(-1)[geo.up]
            new_fac, new_ti = rotor_wind(self.sim.wake, self.wake_constants, self.crespo, geo, ct_up, ti_up,
                                         cond.wind_speed_m_s, cond.turbulence_intensity, shape, self.diameter_m)
            done = np.allclose(new_fac, fac, rtol=0, atol=1e-12) and np.allclose(new_ti, ti, rtol=0, atol=1e-12)
            fac, ti = new_fac, new_ti
            if done:
                break
        v = state.ambient_m_s * fac
        op = self._operating_point(v, demand, out)
        t = self.sim.turbine
        for name in ("rotor_speed_rad_s", "gen_torque_nm", "pitch_rad", "pitch_integral", "ct", "thrust_n",
                     "power_w", "saturated"):
            setattr(state, name, op[name])
        state.gen_speed_filt_rad_s = op["rotor_speed_rad_s"] * t.gearbox_ratio
        state.wind_speed_m_s = v
        state.est_rotor_speed_rad_s = op["rotor_speed_rad_s"]
        state.est_integral_m_s = v
        state.wind_speed_est_m_s = v
        state.available_power_w = np.where(out, 0.0, available_power_w(self.estimator_law, v))
        state.in_service = ~out
        state.wind_factor_prev = fac
        state.wind_factor_next = fac
        state.ti_now = ti
        state.ti_next = ti
        state.hist[0] = op["ct"]
        state.hist[1] = ti
        state.wake_sigma_m_s = wake_turbulence_sigma_m_s(self.sim.wake.wake_turbulence_gain, cond.wind_speed_m_s[:, None],
                                                         ti, cond.turbulence_intensity[:, None])

    def _operating_point(self, v: np.ndarray, demand: np.ndarray, out: np.ndarray) -> dict[str, np.ndarray]:
        op = self.steady_operating_point(v, demand)
        if out.any():
            parked = parked_operating_point(self.sim.turbine, self.sim.controller, self.table, v)
            op = {k: np.where(out, parked[k], op[k]) for k in op}
        return op

    def steady_operating_point(self, wind_speed_m_s: np.ndarray, power_demand_w: np.ndarray) -> dict[str, np.ndarray]:
        """Steady state of turbines in uniform wind under the tracking law (see :mod:`.steady`); the
        compiled backend solves it in a kernel, to the same bits."""
        if self.compiled_control:
            return self._kernels.steady_operating_point(wind_speed_m_s, power_demand_w)
        return steady_operating_point(self.sim.turbine, self.sim.controller, self.table, wind_speed_m_s, power_demand_w)

    def _wake_turbulence(self, cond: FarmConditions, rngs, duration_s: np.ndarray):
        """Unit-std Kaimal series per rotor for wake-generated turbulence, or None when off.

        Drawn after the inflow fluctuations from the same per-farm generator, each farm's for
        its own ``duration_s`` (B,); a shorter series is padded with its last sample (never read).
        """
        gain = self.sim.wake.wake_turbulence_gain
        if gain == 0:
            return None
        if rngs is None or len(rngs) != cond.batch_size:
            raise ValueError(
                "rngs: one numpy Generator per farm is needed for the wake turbulence "
                "(or set WakeParams.wake_turbulence_gain = 0)"
            )
        u = cond.wind_speed_m_s
        parts = []
        for dur in np.unique(duration_s):
            group = np.flatnonzero(duration_s == dur)
            parts.append((group, kaimal_batch([rngs[b] for b in group], cond.n_turbines, float(dur) + 10.0, u[group],
                                              1.0 / u[group], self.sim.inflow,
                                              length_m=self.sim.wake.wake_turbulence_length_m)))
        if len(parts) == 1:
            series = parts[0][1]
        else:
            samples = max(part.shape[-1] for _, part in parts)
            series = np.empty((cond.batch_size, cond.n_turbines, samples), dtype=np.float32)
            for group, part in parts:
                series[group] = np.pad(part, ((0, 0), (0, 0), (0, samples - part.shape[-1])), mode="edge")
        return np.ascontiguousarray(series.transpose(2, 0, 1))  # time-major (S, B, N)

    def _fluctuations(self, cond: FarmConditions, rngs, duration_s: np.ndarray, stream: np.ndarray, cross: np.ndarray):
        """Ambient fluctuation series per lane, advected in the initial wind frame (see :mod:`.inflow`)."""
        if not np.any(cond.fluctuation_intensity > 0):
            return None, None, None
        if rngs is None or len(rngs) != cond.batch_size:
            raise ValueError("rngs: one numpy Generator per farm is needed when fluctuation_intensity > 0")
        d = self.diameter_m
        lane = lanes(cross, d)
        lane -= lane.min(axis=1, keepdims=True)
        u = cond.wind_speed_m_s[:, None]
        lead = (stream - stream.min(axis=1, keepdims=True)) / u
        offset = lead.max(axis=1, keepdims=True) - lead
        # Each farm draws its own series from its own generator, sized by its own layout
        # (its advection lead rounded up to 128 s) and episode length, so that farm b of a
        # batch draws exactly what it would draw alone; farms of the same size are
        # synthesised together.
        n_lanes = lane.max(axis=1) + 1
        lead_s = 128.0 * np.ceil(offset.max(axis=1) / 128.0)
        active = cond.fluctuation_intensity > 0
        sizes = {(int(n_lanes[b]), float(lead_s[b]), float(duration_s[b])) for b in np.flatnonzero(active)}
        nlanes = int(n_lanes.max())
        samples = int(np.ceil((duration_s + 10.0 + lead_s).max() / self.sim.inflow.sample_dt_s)) + 2
        series = np.zeros((cond.batch_size, nlanes, samples), dtype=np.float32)
        for lanes_b, lead_b, dur_b in sorted(sizes):
            group = np.flatnonzero(active & (n_lanes == lanes_b) & (lead_s == lead_b) & (duration_s == dur_b))
            part = kaimal_batch([rngs[b] for b in group], lanes_b, dur_b + 10.0 + lead_b, u[group, 0],
                                cond.fluctuation_intensity[group], self.sim.inflow)
            series[group[:, None], np.arange(lanes_b)[None, :], : part.shape[-1]] = part
            series[group, :lanes_b, part.shape[-1]:] = part[..., -1:]  # never read; edge value
        lane_flat = np.arange(cond.batch_size)[:, None] * nlanes + lane
        return series, lane_flat, offset

    # ------------------------------------------------------------------ partial reset
    def reset_subset(
        self,
        state: FarmState,
        mask: np.ndarray,
        cond: FarmConditions,
        power_demand_w: np.ndarray,
        rngs: list[np.random.Generator] | None = None,
        duration_s: float | np.ndarray = 1000.0,
    ) -> FarmState:
        """The batch state with the farms where ``mask`` is true replaced by fresh steady states.

        ``cond``, ``power_demand_w`` and ``rngs`` describe only the masked farms, in order.
        The other farms continue untouched; a farm's future does not depend on its
        neighbours in the batch, so this equals resetting it alone.
        """
        from .merge import merge_states

        mask = np.asarray(mask, dtype=bool)
        if mask.shape != state.head.shape:
            raise ValueError(f"mask: expected shape {state.head.shape}, got {mask.shape}")
        if mask.all():
            return self.reset(cond, power_demand_w, rngs, duration_s)
        if not mask.any():
            return state
        fresh = self.reset(cond, power_demand_w, rngs, duration_s)
        idx = np.flatnonzero(mask)
        merged = merge_conditions(state.conditions, idx, cond)
        stream, cross = wind_frame(merged.turbine_xy_m, merged.wind_direction_deg)
        length = history_length(self.max_lag_ticks(merged, stream), max(state.hist.shape[1], fresh.hist.shape[1]))
        out = merge_states(state, fresh, idx, merged, length)
        out.stream_m, out.cross_m = stream, cross
        if not self.compiled_control:
            out.geometry = None  # rebuilt on the next tick
        phase = out.steps % self.sim.steps_per_wake_tick
        out.aligned = bool(np.all(phase == phase[0]))
        return out

    # ------------------------------------------------------------------ visualisation
    def hub_height_field(self, state: FarmState, farm_index: int, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Wind speed (m/s) at hub height on points (x east, y north) of one farm, now.

        Each upstream turbine's deficit at a point uses the thrust coefficient and
        turbulence intensity that turbine had when the air now at the point left it, read
        from the same wake history, with the same model and superposition as the rotors
        (so travelling wake fronts show), along the direction at that emission time.
        Points upstream of a rotor get no deficit from it; lags beyond the history (points
        far downstream of the farm) read its oldest sample. Ambient fluctuations are shown
        as the farm-mean ambient speed.
        """
        from .field import hub_height_field

        return hub_height_field(self, state, int(farm_index), x_m, y_m)
