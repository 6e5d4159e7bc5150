"""The compiled kernels' dispatch: one :class:`KernelSet` per :class:`~.farm.FarmModel`, and numba's threads.

The kernels, one file per clock: the control step (:mod:`.control_kernels`), the wake tick
(:mod:`.wake_kernels`) and the steady operating points a reset starts from
(:mod:`.steady_kernels`). All call the compiled twins of the generic laws (:mod:`.controller`,
:mod:`.estimator`, :mod:`.wake`, :mod:`.turbine`, see :mod:`.ufuncs`), so the physics is written
once and the numpy path (:mod:`.step_numpy`, :mod:`.steady`) is its readable reference and test
oracle. They take the laws' constants as parameter NamedTuples (:class:`ControlConstants`,
:class:`WakeConstants`), handed over as records (:mod:`.records`). ``cache=True`` keeps the
compiled code on disk; no ``fastmath`` (it would reorder floating-point sums and break the
agreement with numpy), so SIMD changes no bit. Farms are independent, so a farm's result does not
depend on the batch or on the thread that computes it.

Threads: the parallel variants (``prange`` over slabs of farms, :mod:`.slabs`; the wake tick
over chunks of 32) run when :class:`~.threads.ThreadChooser` says (``SimParams.num_threads``: a
fixed count, 1 by default, or ``"auto"``, which times the calls and keeps threads only while they
pay), and only from the main thread of the process that first started numba's threads. numba's
``workqueue`` layer is neither thread- nor fork-safe (and with any layer a forked child inherits
no thread pool), so a forked child, or a second thread, runs the serial kernels instead.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .control_kernels import ControlConstants, _control_parallel, _control_serial, control_constants
from .records import as_record
from .state import FarmState
from .steady import BISECTION_STEPS, MIN_ROTOR_SPEED_RAD_S, pitch_grid_rad
from .steady_kernels import STEADY_KEYS, steady_points
from .threads import ThreadChooser
from .wake.geometry import point_classes
from .wake_kernels import (
    RotorPoints, WakeConstants, _wake_parallel, _wake_serial, find_pairs, reset_ambient, reset_tick_wind, wake_constants,
)

if TYPE_CHECKING:
    from .farm import FarmModel

__all__ = ["STEADY_KEYS", "ControlConstants", "KernelSet", "WakeConstants", "control_constants", "wake_constants"]


_EMPTY_XI = np.zeros((0, 1, 1), dtype=np.float32)
_EMPTY_FLUCT = np.zeros((1, 1, 0), dtype=np.float32)
_EMPTY_LANE = np.zeros((1, 1), dtype=np.int64)
_EMPTY_F2 = np.zeros((1, 1))


class KernelSet:
    """The kernels bound to one :class:`~apc_env.core.FarmModel`'s constants."""

    def __init__(self, m: "FarmModel") -> None:
        self.control = as_record(control_constants(m))
        self.wake = as_record(wake_constants(m))
        self.coeffs = np.ascontiguousarray(m.table.coeffs)
        points = np.ascontiguousarray(m.points, dtype=float)
        self.rotor = tuple(RotorPoints(points, *point_classes(points)))  # plain: see _wake_serial
        self.chooser = ThreadChooser(m.sim.num_threads)
        self.pitch_grid_rad = pitch_grid_rad()
        sim = m.sim
        self.steps_per_tick, self.control_dt_s, self.sample_dt_s = sim.steps_per_wake_tick, sim.control_dt_s, sim.inflow.sample_dt_s

    def control_step(self, state: FarmState, demand: np.ndarray) -> int:
        """One control step of every farm; demands are clipped inside. Returns the kernel's status:
        -1 if a demand is NaN or inf (nothing stepped), 1 if farm 0's wake tick is due, else 0."""
        ctl, flags = state.new_blocks()
        args = (state.ctl, ctl, flags, demand, state.wake, state.steps, state.time_s, state.trip_time_s,
                self.control, self.coeffs)
        status = self.chooser.run("control", ctl.shape[1], _control_serial, _control_parallel, *args)
        if status >= 0:
            state.commit_blocks(ctl, flags)
        return status

    def steady_operating_point(self, wind_speed_m_s: np.ndarray, power_demand_w: np.ndarray) -> dict[str, np.ndarray]:
        """:func:`~.steady.steady_operating_point` compiled: the same dict, the same bits."""
        v = np.asarray(wind_speed_m_s, dtype=float)
        demand = np.broadcast_to(np.asarray(power_demand_w, dtype=float), v.shape)
        out = np.empty((len(STEADY_KEYS), v.size))
        sat = np.empty(v.size, dtype=np.bool_)
        steady_points(self.control, self.coeffs, self.pitch_grid_rad, BISECTION_STEPS, MIN_ROTOR_SPEED_RAD_S,
                      np.ascontiguousarray(v.reshape(-1)), np.ascontiguousarray(demand.reshape(-1)), out, sat)
        op = {key: row.reshape(v.shape) for key, row in zip(STEADY_KEYS, out)}
        op["saturated"] = sat.reshape(v.shape)
        return op

    def wake_tick(self, state: FarmState, mask: np.ndarray | None) -> None:
        """One wake tick of the farms in ``mask`` (all if None)."""
        bsz = state.head.size
        farms = np.arange(bsz) if mask is None else np.flatnonzero(mask)
        arrays = (state.hist, state.head, state.ctl, state.wake, state.stream_m, state.cross_m, state.time_s)
        inflow = _inflow(state)
        args = (farms, arrays, inflow, self.wake, self.rotor, self._pairs(state, arrays, inflow))
        self.chooser.run("wake", farms.size, _wake_serial, _wake_parallel, *args, tasks=False)

    def _pairs(self, state: FarmState, arrays: tuple, inflow: tuple) -> tuple:
        """The state's wake pairs (:func:`~.wake_kernels.find_pairs`), found again whenever its conditions or
        wind frame are other arrays than those they were found for (a reset, a merge, a selection of farms)."""
        found = state.wake_pairs
        if found is not None and found[0] is state.conditions and found[1] is state.stream_m and found[2] is state.cross_m:
            return found[3]
        bsz, nt = state.batch_shape
        count = np.empty((bsz, nt), dtype=np.int64)
        find_pairs(arrays, inflow, self.wake, count, np.empty((bsz, nt, 0, 2), dtype=np.int64), np.empty((bsz, nt, 0, 4)))
        slots = max(1, int(count.max()))
        pairs = (count, np.zeros((bsz, nt, slots, 2), dtype=np.int64), np.zeros((bsz, nt, slots, 4)))
        find_pairs(arrays, inflow, self.wake, *pairs)
        state.wake_pairs = (state.conditions, state.stream_m, state.cross_m, pairs)
        return pairs

    def reset_ambient(self, state: FarmState) -> np.ndarray:
        """(B, N) the ambient speed at every rotor now: what a reset settles the farm in."""
        out = np.empty(state.batch_shape)
        reset_ambient(_inflow(state), state.time_s, self.sample_dt_s, out)
        return out

    def reset_tick_wind(self, state: FarmState) -> None:
        """A reset's rotor wind now and its ramp towards the next tick's (after the settle), in the state."""
        reset_tick_wind(_inflow(state), state.wake, state.time_s, self.steps_per_tick, self.control_dt_s,
                        self.sample_dt_s)


def _inflow(state: FarmState) -> tuple:
    """The fields of :class:`~.wake_kernels.WakeInflow` of a state, as a plain tuple (empty series
    where there are none)."""
    cond = state.conditions
    dynamic = cond.direction_times_s is not None
    dir_t = cond.direction_times_s if dynamic else _EMPTY_F2
    dir_d = cond.direction_deg if dynamic else _EMPTY_F2
    xi = _EMPTY_XI if state.wake_xi is None else state.wake_xi
    if state.fluct is None:
        fluct, lane, offset = _EMPTY_FLUCT, _EMPTY_LANE, _EMPTY_F2
    else:
        fluct, lane, offset = state.fluct, state.fluct_lane, state.fluct_offset_s
    return (cond.turbine_xy_m, cond.wind_speed_m_s, cond.turbulence_intensity, dir_t, dir_d, cond.turning,
            xi, fluct, lane, offset)

