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

Arrays carry a leading batch axis B; per-turbine arrays are (B, N). ``reset`` builds a state
at the steady state of the initial demands (wakes included); ``step`` advances it in place
(the wake history is a large ring buffer that a pure function would have to copy).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import wake as wk
from .controller import ControllerParams, TorqueCurve, pitch_gain_schedule
from .estimator import EstimatorParams, available_power_w, estimator_step
from .inflow import InflowParams, kaimal_batch, lanes, wind_frame
from .turbine import AeroTable, TurbineParams, aero_torque_thrust, load_aero_table


@dataclass(frozen=True)
class SimParams:
    """Everything that is the same for all farms of a batch: models, constants and clocks."""

    turbine: TurbineParams = field(default_factory=TurbineParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    wake: WakeParams = field(default_factory=lambda: wk.WakeParams())
    inflow: InflowParams = field(default_factory=InflowParams)
    control_dt_s: float = 0.1
    n_substeps: int = 1
    wake_dt_s: float = 1.0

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

    @property
    def physics_dt_s(self) -> float:
        return self.control_dt_s / self.n_substeps

    @property
    def steps_per_wake_tick(self) -> int:
        return int(round(self.wake_dt_s / self.control_dt_s))


WakeParams = wk.WakeParams


@dataclass(frozen=True)
class FarmConditions:
    """Per-farm inputs of a batch: layout and ambient wind, each with a leading axis B."""

    turbine_xy_m: np.ndarray  # (B, N, 2), x east, y north
    wind_speed_m_s: np.ndarray  # (B,)
    wind_direction_deg: np.ndarray  # (B,), meteorological: 270 blows from the west
    turbulence_intensity: np.ndarray  # (B,), ambient, wake-expansion input
    fluctuation_intensity: np.ndarray  # (B,), std of seeded longitudinal fluctuations / mean

    def __post_init__(self) -> None:
        xy = np.asarray(self.turbine_xy_m, dtype=float)
        if xy.ndim != 3 or xy.shape[-1] != 2 or xy.shape[1] < 1:
            raise ValueError(f"turbine_xy_m: expected shape (B, N, 2), got {xy.shape}")
        b = xy.shape[0]
        object.__setattr__(self, "turbine_xy_m", xy)
        checks = {
            "wind_speed_m_s": (3.0, 25.0),
            "wind_direction_deg": (-360.0, 720.0),
            "turbulence_intensity": (0.0, 0.5),
            "fluctuation_intensity": (0.0, 0.5),
        }
        for name, (lo, hi) in checks.items():
            v = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (b,)).copy()
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{name}: must be finite, got {v}")
            if np.any(v < lo) or np.any(v > hi):
                raise ValueError(f"{name}: must lie in [{lo}, {hi}], got {v}")
            object.__setattr__(self, name, v)
        if not np.all(np.isfinite(xy)):
            raise ValueError("turbine_xy_m: must be finite")
        d = np.linalg.norm(xy[:, :, None, :] - xy[:, None, :, :], axis=-1)
        d[:, np.arange(xy.shape[1]), np.arange(xy.shape[1])] = np.inf
        if np.any(d < 1.0):
            raise ValueError("turbine_xy_m: two turbines of a farm are closer than 1 m")

    @property
    def batch_size(self) -> int:
        return self.turbine_xy_m.shape[0]

    @property
    def n_turbines(self) -> int:
        return self.turbine_xy_m.shape[1]

    def select(self, idx: np.ndarray) -> "FarmConditions":
        """The conditions of a subset of farms."""
        return FarmConditions(
            self.turbine_xy_m[idx],
            self.wind_speed_m_s[idx],
            self.wind_direction_deg[idx],
            self.turbulence_intensity[idx],
            self.fluctuation_intensity[idx],
        )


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


@dataclass
class WakeGeometry:
    """The (upstream j, downstream i) pairs that can interact, flattened over the batch."""

    farm: np.ndarray  # (K,) farm index b
    up: np.ndarray  # (K,) flat index b * N + j
    down: np.ndarray  # (K,) flat index b * N + i
    dx_m: np.ndarray  # (K,)
    r2_points_m2: np.ndarray  # (K, P) squared distance of each downstream rotor point from the wake axis
    lag_ticks: np.ndarray  # (K,) advection delay in wake ticks, minus the one-tick look-ahead
    history_len: int
    lag_whole: np.ndarray = field(init=False)  # (K,) whole ticks of the lag
    lag_frac: np.ndarray = field(init=False)  # (K,) fraction of a tick
    waked: np.ndarray = field(init=False)  # (G,) flat index of each downstream rotor with pairs
    group_start: np.ndarray = field(init=False)  # (G,) first pair of each, pairs sorted by ``down``

    def __post_init__(self) -> None:
        self.lag_whole = np.floor(self.lag_ticks).astype(np.intp)
        self.lag_frac = self.lag_ticks - self.lag_whole
        if np.any(np.diff(self.down) < 0):
            raise ValueError("WakeGeometry: pairs must be sorted by downstream rotor")
        self.waked, self.group_start = np.unique(self.down, return_index=True)


@dataclass
class FarmState:
    """The complete dynamic state of a batch of farms. Per-turbine arrays are (B, N)."""

    time_s: np.ndarray
    steps: np.ndarray  # control steps since reset, per farm
    rotor_speed_rad_s: np.ndarray
    gen_speed_filt_rad_s: np.ndarray
    gen_torque_nm: np.ndarray
    pitch_rad: np.ndarray
    pitch_integral: np.ndarray
    est_rotor_speed_rad_s: np.ndarray
    est_integral_m_s: np.ndarray
    wind_speed_est_m_s: np.ndarray
    power_demand_w: np.ndarray
    power_w: np.ndarray
    thrust_n: np.ndarray
    ct: np.ndarray
    saturated: np.ndarray
    wind_speed_m_s: np.ndarray  # rotor-effective, true
    available_power_w: np.ndarray
    # wake
    wind_factor_prev: np.ndarray  # rotor-effective wind / ambient at the last tick
    wind_factor_next: np.ndarray  # ... at the next tick
    wind_tick: np.ndarray  # (B, N) rotor wind at the last wake tick
    wind_rate: np.ndarray  # (B, N) its change per control step until the next tick
    ti_now: np.ndarray  # turbulence intensity at each rotor, for the current tick
    ti_next: np.ndarray
    hist_ct: np.ndarray  # (L, B, N) ring buffer of thrust coefficients at the wake ticks (time-major)
    hist_ti: np.ndarray  # (L, B, N)
    head: np.ndarray  # (B,) ring position of the newest sample
    geometry: WakeGeometry
    # inflow
    conditions: FarmConditions
    ambient_m_s: np.ndarray  # (B, N) ambient speed at each rotor at reset
    aligned: bool  # all farms at the same phase of the wake clock (the common case)
    fluct: np.ndarray | None  # (B, lanes, S) fluctuation series or None
    fluct_lane: np.ndarray | None  # (B, N) flat index b * lanes + lane
    fluct_offset_s: np.ndarray | None  # (B, N) time shift of each turbine into its series
    wake_sigma_m_s: np.ndarray  # (B, N) std of the wake-generated turbulence at each rotor
    wake_xi: np.ndarray | None  # (S, B, N) unit-std wake turbulence series (time-major), or None


class FarmModel:
    """Loads the tables once and binds the models of :class:`SimParams` for stepping."""

    def __init__(self, sim: SimParams | None = None) -> None:
        self.sim = sim or SimParams()
        self.table: AeroTable = load_aero_table()
        self.curve = TorqueCurve.from_params(self.sim.controller)
        t = self.sim.turbine
        c = self.sim.controller
        self.points = wk.rotor_points(self.sim.wake, t.rotor_radius_m)
        self._dt = self.sim.physics_dt_s
        self._filter_alpha = 1.0 - np.exp(-self._dt * c.speed_filter_corner_rad_s)
        self._max_pitch = np.deg2rad(c.max_pitch_deg)
        self._min_pitch = np.deg2rad(c.min_pitch_deg)
        self._pitch_step = np.deg2rad(c.max_pitch_rate_deg_s) * self._dt
        self._torque_step = c.max_torque_rate_nm_s * self._dt
        self._q_coef = 0.5 * t.air_density_kg_m3 * t.rotor_area_m2
        self._dt_over_j = self._dt / t.drivetrain_inertia_kg_m2
        self._knee = np.deg2rad(c.pitch_gain_knee_deg)

    # ------------------------------------------------------------------ stepping
    def step(self, state: FarmState, power_demand_w: np.ndarray) -> FarmState:
        """Advance every farm by one control step with the given (B, N) power demands (W).

        Demands are clipped to [0, rated power]: a turbine cannot be asked for more.
        """
        demand = np.asarray(power_demand_w, dtype=float)
        if demand.shape != state.power_w.shape:
            raise ValueError(f"power_demand_w: expected shape {state.power_w.shape}, got {demand.shape}")
        if not np.isfinite(np.add.reduce(demand, axis=None)):  # any NaN or inf makes the sum non-finite
            raise ValueError("power_demand_w: contains NaN or inf")
        sim = self.sim
        t = sim.turbine
        c = sim.controller
        demand = np.minimum(np.maximum(demand, 0.0), t.rated_power_w)
        k = sim.steps_per_wake_tick
        if state.aligned:
            v = state.wind_tick + state.wind_rate * float(int(state.steps[0]) % k)
        else:
            v = state.wind_tick + state.wind_rate * (state.steps % k)[:, None]
        q = self._q_coef * v * v
        qv = q * v
        r_over_v = t.rotor_radius_m / v
        p_over_eta = demand / t.generator_efficiency
        n = t.gearbox_ratio
        omega = state.rotor_speed_rad_s
        wf = state.gen_speed_filt_rad_s
        torque = state.gen_torque_nm
        pitch = state.pitch_rad
        pint = state.pitch_integral
        w_rated = c.rated_gen_speed_rad_s
        for _ in range(sim.n_substeps):
            cp, ct = self.table.lookup(omega * r_over_v, pitch)
            aero = qv * cp / omega
            wf = wf + self._filter_alpha * (n * omega - wf)
            greedy = self.curve.greedy_torque(wf, pitch)
            track = p_over_eta / wf
            cmd = np.minimum(np.minimum(greedy, track), c.max_torque_nm)
            torque = torque + np.minimum(np.maximum(cmd - torque, -self._torque_step), self._torque_step)
            err = wf - w_rated
            gk = 1.0 / (1.0 + pitch / self._knee)
            gki = gk * c.pitch_ki
            pint = np.minimum(np.maximum(pint + err * self._dt, self._min_pitch / gki), self._max_pitch / gki)
            pcmd = np.minimum(np.maximum(gk * (c.pitch_kp_s * err) + gki * pint, self._min_pitch), self._max_pitch)
            pitch = pitch + np.minimum(np.maximum(pcmd - pitch, -self._pitch_step), self._pitch_step)
            omega = omega + self._dt_over_j * (aero - n * torque)
        omega = np.maximum(omega, 1e-2)
        state.rotor_speed_rad_s = omega
        state.gen_speed_filt_rad_s = wf
        state.gen_torque_nm = torque
        state.pitch_rad = pitch
        state.pitch_integral = pint
        state.ct = ct
        state.thrust_n = q * ct
        state.power_w = torque * (n * omega) * t.generator_efficiency
        state.power_demand_w = demand
        state.wind_speed_m_s = v
        state.saturated = self.curve.saturated(greedy, track, pitch, c.saturation_margin)
        est_w, est_i, v_hat = estimator_step(
            t, self.table, sim.estimator, state.est_rotor_speed_rad_s, state.est_integral_m_s,
            state.wind_speed_est_m_s, omega, torque, pitch, sim.control_dt_s,
        )
        state.est_rotor_speed_rad_s = est_w
        state.est_integral_m_s = est_i
        state.wind_speed_est_m_s = v_hat
        state.available_power_w = available_power_w(t, self.table, v_hat)
        state.steps = state.steps + 1
        state.time_s = state.time_s + sim.control_dt_s
        due = state.steps % k == 0
        if state.aligned:
            if due[0]:
                self._wake_tick(state, None)
        elif due.any():
            self._wake_tick(state, None if due.all() else due)
        return state

    def _next_tick_wind(self, state: FarmState, farms: np.ndarray | slice, first: bool = False) -> None:
        """Rotor wind of the given farms at their next wake tick, and the ramp towards it.

        The rotor wind is evaluated at the wake ticks and interpolated linearly in between:
        the wake factor is linear between ticks by construction, the wake turbulence series
        is sampled at the tick interval, and the ambient fluctuations (1 s samples) lose
        only what varies faster than the tick. ``first``: also set the wind at the reset.
        """
        k = self.sim.steps_per_wake_tick
        t_next = state.time_s[farms] + k * self.sim.control_dt_s
        if first:
            state.wind_tick[farms] = self._rotor_wind_at(state, farms, state.time_s[farms], state.wind_factor_prev[farms])
        else:
            state.wind_tick[farms] = state.wind_tick[farms] + k * state.wind_rate[farms]
        nxt = self._rotor_wind_at(state, farms, t_next, state.wind_factor_next[farms])
        state.wind_rate[farms] = (nxt - state.wind_tick[farms]) * (1.0 / k)

    def _rotor_wind_at(self, state: FarmState, farms, time_s: np.ndarray, factor: np.ndarray) -> np.ndarray:
        """Ambient wind times wake factor, plus wake turbulence, at ``time_s`` (b,), (b, N)."""
        v = self._ambient(state, farms, time_s) * factor
        if state.wake_xi is not None:
            v = v + state.wake_sigma_m_s[farms] * self._wake_noise(state, farms, time_s)
        return np.maximum(v, 1.0)

    def _wake_noise(self, state: FarmState, farms, times: np.ndarray) -> np.ndarray:
        """Unit-std wake turbulence (..., b, N) of the given farms' rotors at ``times`` (..., b).

        The series are stored time-major (S, B, N): at one time the values of all farms are
        one contiguous block (cache-friendly at large B).
        """
        xi = state.wake_xi
        s, b, n = xi.shape
        pos = np.minimum(times * (1.0 / self.sim.inflow.sample_dt_s), s - 1.000001)
        f, i0 = np.modf(pos)
        rows = np.arange(b * n).reshape(b, n)[farms]
        base = (i0.astype(np.intp) * (b * n))[..., None] + rows
        flat = xi.reshape(-1)
        lo = flat.take(base)
        return lo + f[..., None] * (flat.take(base + b * n) - lo)

    def _wake_sigma(self, cond: FarmConditions, ti: np.ndarray) -> np.ndarray:
        """Std (m/s) of wake-generated turbulence: gain * U * sqrt(TI^2 - TI0^2)."""
        ti0 = cond.turbulence_intensity[:, None]
        added = np.sqrt(np.maximum(ti * ti - ti0 * ti0, 0.0))
        return self.sim.wake.wake_turbulence_gain * cond.wind_speed_m_s[:, None] * added

    def _ambient(self, state: FarmState, farms, times: np.ndarray) -> np.ndarray:
        """Ambient speed (m/s) at the given farms' rotors at ``times`` (..., b): mean plus
        the advected fluctuation, shape (..., b, N)."""
        u = state.conditions.wind_speed_m_s[farms][:, None]
        shape = times.shape + (state.power_w.shape[1],)
        if state.fluct is None:
            return np.broadcast_to(u, shape)
        dt = self.sim.inflow.sample_dt_s
        s = state.fluct.shape[-1]
        pos = np.minimum(np.maximum((times[..., None] + state.fluct_offset_s[farms]) / dt, 0.0), s - 1.000001)
        f, i0 = np.modf(pos)
        flat = state.fluct.reshape(-1)
        base = state.fluct_lane[farms] * s + i0.astype(np.intp)
        return u + (1.0 - f) * flat.take(base) + f * flat.take(base + 1)

    # ------------------------------------------------------------------ wake
    def _wake_tick(self, state: FarmState, mask: np.ndarray | None) -> None:
        """Store this tick's Ct and TI and compute every rotor's wind for the next tick."""
        b_all = np.arange(state.head.size)
        farms = b_all if mask is None else b_all[mask]
        head = (state.head[farms] + 1) % state.hist_ct.shape[0]
        state.head[farms] = head
        if mask is None and np.all(head == head[0]):
            state.hist_ct[head[0]] = state.ct
            state.hist_ti[head[0]] = state.ti_next
        else:
            state.hist_ct[head, farms] = state.ct[farms]
            state.hist_ti[head, farms] = state.ti_next[farms]
        state.ti_now[farms] = state.ti_next[farms]
        g = state.geometry
        sel = slice(None) if mask is None else mask[g.farm]
        ct_up, ti_up = self._delayed(state, g, sel)
        fac, ti = self._rotor_wind(state, g, sel, ct_up, ti_up)
        state.wind_factor_prev[farms] = state.wind_factor_next[farms]
        state.wind_factor_next[farms] = fac[farms]
        state.ti_next[farms] = ti[farms]
        state.wake_sigma_m_s[farms] = self._wake_sigma(state.conditions, state.ti_now)[farms]
        self._next_tick_wind(state, slice(None) if mask is None else farms)

    def _delayed(self, state: FarmState, g: WakeGeometry, sel) -> tuple[np.ndarray, np.ndarray]:
        """Upstream Ct and TI of each pair at the time its air left the upstream rotor."""
        f = g.lag_frac[sel]
        length, bsz, nt = state.hist_ct.shape
        pos = (state.head[g.farm[sel]] - g.lag_whole[sel]) % length
        i0 = pos * (bsz * nt) + g.up[sel]
        i1 = i0 + np.where(pos == 0, (length - 1) * bsz * nt, -bsz * nt)
        hct = state.hist_ct.reshape(-1)
        hti = state.hist_ti.reshape(-1)
        ct = (1.0 - f) * hct.take(i0) + f * hct.take(i1)
        ti = (1.0 - f) * hti.take(i0) + f * hti.take(i1)
        return ct, ti

    def _rotor_wind(self, state: FarmState, g: WakeGeometry, sel, ct_up: np.ndarray, ti_up: np.ndarray):
        """Rotor-effective wind factor and turbulence intensity of every rotor, (B, N) each.

        Sum-of-squares superposition of relative deficits at each rotor point, rotor
        effective speed as the cube root of the mean cube over the points (FLORIS's
        ``average_velocity``), added turbulence as FLORIS: the largest of
        sqrt(TI0^2 + (overlap * TI_add)^2) over upstream turbines.
        """
        sim = self.sim
        shape = state.power_w.shape
        nflat = shape[0] * shape[1]
        npts = self.points.shape[0]
        d = sim.turbine.rotor_diameter_m
        dx = g.dx_m[sel]
        down = g.down[sel]
        farm = g.farm[sel]
        deficit = wk.gauss_deficit(sim.wake, ct_up, ti_up, dx, g.r2_points_m2[sel], d)
        threshold = sim.wake.overlap_threshold_m_s / state.conditions.wind_speed_m_s[farm]
        overlap = np.count_nonzero(deficit > threshold[:, None], axis=1) * (1.0 / npts)
        ti0 = state.conditions.turbulence_intensity
        ti_add = overlap * wk.added_turbulence(sim.wake, ct_up, ti0[farm], dx, d)
        ti_max = np.zeros(nflat)
        np.maximum.at(ti_max, down, ti_add)
        ti = np.sqrt(ti0[:, None] ** 2 + ti_max.reshape(shape) ** 2)
        fac = np.ones(nflat)
        if down.size:
            if isinstance(sel, slice):
                waked, starts = g.waked, g.group_start
            else:
                waked, starts = np.unique(down, return_index=True)
            sumsq = np.add.reduceat(deficit * deficit, starts, axis=0)
            u_rel = np.maximum(1.0 - np.sqrt(sumsq), 0.0)
            fac[waked] = np.cbrt(np.mean(u_rel * u_rel * u_rel, axis=1))
        return fac.reshape(shape), ti

    def _geometry(self, cond: FarmConditions, min_history: int = 0) -> WakeGeometry:
        """Pairs that can interact, with their distances, rotor-point offsets and delays."""
        sim = self.sim
        r = sim.turbine.rotor_radius_m
        stream, cross = wind_frame(cond.turbine_xy_m, cond.wind_direction_deg)
        dx = stream[:, None, :] - stream[:, :, None]  # [b, j, i]: i downstream of j
        dy = cross[:, None, :] - cross[:, :, None]
        ti0 = cond.turbulence_intensity[:, None, None]
        keep = (dx > 1.0) & (np.abs(dy) < wk.cutoff_distance_m(sim.wake, dx, ti0, 2.0 * r))
        b, j, i = np.nonzero(keep)
        order = np.lexsort((j, i, b))  # by farm, then downstream rotor: groups for the reductions
        b, j, i = b[order], j[order], i[order]
        nt = cond.n_turbines
        dxk = dx[b, j, i]
        u_adv = sim.wake.advection_factor * cond.wind_speed_m_s[b]
        lag = np.maximum(dxk / u_adv / sim.wake_dt_s - 1.0, 0.0)
        extent = np.max(np.linalg.norm(cond.turbine_xy_m[:, :, None] - cond.turbine_xy_m[:, None], axis=-1))
        slowest = sim.wake.advection_factor * 3.0
        length = max(int(np.ceil(max(extent / slowest / sim.wake_dt_s, lag.max(initial=0.0)))) + 3, min_history)
        return WakeGeometry(
            farm=b,
            up=b * nt + j,
            down=b * nt + i,
            dx_m=dxk,
            r2_points_m2=(dy[b, j, i][:, None] + self.points[None, :, 0]) ** 2 + self.points[None, :, 1] ** 2,
            lag_ticks=lag,
            history_len=length,
        )

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        cond: FarmConditions,
        power_demand_w: np.ndarray,
        rngs: list[np.random.Generator] | None = None,
        duration_s: float = 1000.0,
    ) -> FarmState:
        """A new state at the steady state of the given demands, wakes included.

        ``rngs`` gives one generator per farm (used only for inflow fluctuations), so that
        farm b of a batch draws exactly what a single farm with the same generator draws.
        """
        bsz, nt = cond.batch_size, cond.n_turbines
        demand = np.asarray(power_demand_w, dtype=float)
        if demand.shape != (bsz, nt):
            raise ValueError(f"power_demand_w: expected shape {(bsz, nt)}, got {demand.shape}")
        if not np.isfinite(demand).all():
            raise ValueError("power_demand_w: contains NaN or inf")
        demand = np.clip(demand, 0.0, self.sim.turbine.rated_power_w)
        geo = self._geometry(cond)
        fluct, lane_idx, offset = self._fluctuations(cond, rngs, duration_s)
        wake_xi = self._wake_turbulence(cond, geo, rngs, duration_s)
        zeros = np.zeros((bsz, nt))
        state = FarmState(
            time_s=np.zeros(bsz), steps=np.zeros(bsz, dtype=np.int64),
            rotor_speed_rad_s=zeros.copy(), gen_speed_filt_rad_s=zeros.copy(), gen_torque_nm=zeros.copy(),
            pitch_rad=zeros.copy(), pitch_integral=zeros.copy(), est_rotor_speed_rad_s=zeros.copy(),
            est_integral_m_s=zeros.copy(), wind_speed_est_m_s=zeros.copy(), power_demand_w=demand,
            power_w=zeros.copy(), thrust_n=zeros.copy(), ct=zeros.copy(), saturated=np.zeros((bsz, nt), bool),
            wind_speed_m_s=zeros.copy(), available_power_w=zeros.copy(),
            wind_factor_prev=np.ones((bsz, nt)), wind_factor_next=np.ones((bsz, nt)),
            wind_tick=zeros.copy(), wind_rate=zeros.copy(), aligned=True,
            ti_now=np.broadcast_to(cond.turbulence_intensity[:, None], (bsz, nt)).copy(),
            ti_next=np.broadcast_to(cond.turbulence_intensity[:, None], (bsz, nt)).copy(),
            hist_ct=np.zeros((geo.history_len, bsz, nt)), hist_ti=np.zeros((geo.history_len, bsz, nt)),
            head=np.zeros(bsz, dtype=np.int64), geometry=geo, conditions=cond,
            ambient_m_s=zeros.copy(), fluct=fluct, fluct_lane=lane_idx, fluct_offset_s=offset,
            wake_sigma_m_s=zeros.copy(), wake_xi=wake_xi,
        )
        state.ambient_m_s = np.array(self._ambient(state, slice(None), state.time_s), dtype=float)
        self._settle(state, demand)
        self._next_tick_wind(state, slice(None), first=True)
        return state

    def _wake_turbulence(self, cond: FarmConditions, geo: WakeGeometry, rngs, duration_s: float):
        """Unit-std Kaimal series per rotor for wake-generated turbulence, or None when off.

        Drawn after the inflow fluctuations from the same per-farm generator.
        """
        gain = self.sim.wake.wake_turbulence_gain
        if gain == 0 or geo.up.size == 0:
            return None
        if rngs is None or len(rngs) != cond.batch_size:
            raise ValueError(
                "rngs: one numpy Generator per farm is needed for the wake turbulence "
                "(or set WakeParams.wake_turbulence_gain = 0)"
            )
        u = cond.wind_speed_m_s
        series = kaimal_batch(list(rngs), cond.n_turbines, duration_s + 10.0, u, 1.0 / u, self.sim.inflow,
                              length_m=self.sim.wake.wake_turbulence_length_m)
        return np.ascontiguousarray(series.transpose(2, 0, 1))  # time-major (S, B, N)

    def _fluctuations(self, cond: FarmConditions, rngs, duration_s: float):
        if not np.any(cond.fluctuation_intensity > 0):
            return None, None, None
        if rngs is None or len(rngs) != cond.batch_size:
            raise ValueError("rngs: one numpy Generator per farm is needed when fluctuation_intensity > 0")
        d = self.sim.turbine.rotor_diameter_m
        stream, cross = wind_frame(cond.turbine_xy_m, cond.wind_direction_deg)
        lane = lanes(cross, d)
        lane -= lane.min(axis=1, keepdims=True)
        u = cond.wind_speed_m_s[:, None]
        lead = (stream - stream.min(axis=1, keepdims=True)) / u
        offset = lead.max(axis=1, keepdims=True) - lead
        # Each farm draws its own series from its own generator, sized by its own layout
        # (its advection lead rounded up to 128 s), so that farm b of a batch draws exactly
        # what it would draw alone; farms of the same size are synthesised together.
        n_lanes = lane.max(axis=1) + 1
        lead_s = 128.0 * np.ceil(offset.max(axis=1) / 128.0)
        active = cond.fluctuation_intensity > 0
        sizes = {(int(n_lanes[b]), float(lead_s[b])) for b in np.flatnonzero(active)}
        nlanes = int(n_lanes.max())
        samples = int(np.ceil((duration_s + 10.0 + lead_s.max()) / self.sim.inflow.sample_dt_s)) + 2
        series = np.zeros((cond.batch_size, nlanes, samples), dtype=np.float32)
        for lanes_b, lead_b in sorted(sizes):
            group = np.flatnonzero(active & (n_lanes == lanes_b) & (lead_s == lead_b))
            part = kaimal_batch([rngs[b] for b in group], lanes_b, duration_s + 10.0 + lead_b, u[group, 0],
                                cond.fluctuation_intensity[group], self.sim.inflow)
            series[group[:, None], np.arange(lanes_b)[None, :], : part.shape[-1]] = part
            series[group, :lanes_b, part.shape[-1]:] = part[..., -1:]  # never read; edge value
        lane_flat = np.arange(cond.batch_size)[:, None] * nlanes + lane
        return series, lane_flat, offset

    def _settle(self, state: FarmState, demand: np.ndarray) -> None:
        """Put every turbine at the steady state of its demand in the steady wake field."""
        g = state.geometry
        shape = demand.shape
        nt = shape[1]
        fac = np.ones(shape)
        ti = state.ti_now.copy()
        for _ in range(nt + 1):
            v = state.ambient_m_s * fac
            op = self.steady_operating_point(v, demand)
            # steady wake: every history sample equals the present
            ct_up = op["ct"].reshape(-1)[g.up]
            ti_up = ti.reshape(-1)[g.up]
            new_fac, new_ti = self._rotor_wind(state, g, slice(None), ct_up, ti_up)
            done = np.allclose(new_fac, fac, rtol=0, atol=1e-12) and np.allclose(new_ti, ti, rtol=0, atol=1e-12)
            fac, ti = new_fac, new_ti
            if done:
                break
        v = state.ambient_m_s * fac
        op = self.steady_operating_point(v, demand)
        t = self.sim.turbine
        state.rotor_speed_rad_s = op["rotor_speed_rad_s"]
        state.gen_speed_filt_rad_s = op["rotor_speed_rad_s"] * t.gearbox_ratio
        state.gen_torque_nm = op["gen_torque_nm"]
        state.pitch_rad = op["pitch_rad"]
        state.pitch_integral = op["pitch_integral"]
        state.ct = op["ct"]
        state.thrust_n = op["thrust_n"]
        state.power_w = op["power_w"]
        state.saturated = op["saturated"]
        state.wind_speed_m_s = v
        state.est_rotor_speed_rad_s = op["rotor_speed_rad_s"].copy()
        state.est_integral_m_s = v.copy()
        state.wind_speed_est_m_s = v.copy()
        state.available_power_w = available_power_w(t, self.table, v)
        state.wind_factor_prev = fac.copy()
        state.wind_factor_next = fac.copy()
        state.ti_now = ti.copy()
        state.ti_next = ti.copy()
        state.hist_ct[:] = op["ct"]
        state.hist_ti[:] = ti
        state.wake_sigma_m_s = self._wake_sigma(state.conditions, ti)

    def steady_operating_point(self, wind_speed_m_s: np.ndarray, power_demand_w: np.ndarray) -> dict[str, np.ndarray]:
        """Steady state of turbines in uniform wind under the tracking law, by bisection.

        At rated generator speed the pitch PI holds the speed if the rotor can give more
        than the demanded torque there; then pitch solves the torque balance on the
        falling side of T_aero(pitch). Otherwise pitch stays at its fine limit and the
        rotor speed solves T_aero(w) = N min(T_greedy, P_dem / (w eta)), whose net torque
        falls through zero exactly once above the greedy (optimal tip-speed) point.
        """
        t = self.sim.turbine
        c = self.sim.controller
        v = np.asarray(wind_speed_m_s, dtype=float)
        p_dem = np.broadcast_to(np.asarray(power_demand_w, dtype=float), v.shape)
        n = t.gearbox_ratio
        wg_rated = c.rated_gen_speed_rad_s
        w_rated = wg_rated / n
        fine = np.full(v.shape, self._min_pitch)

        def gen_torque(wg):
            return np.minimum(np.minimum(self.curve.greedy_torque(wg, fine), p_dem / (wg * t.generator_efficiency)), c.max_torque_nm)

        t_req = gen_torque(np.full(v.shape, wg_rated))
        w_r = np.full(v.shape, w_rated)
        aero0, _, _ = aero_torque_thrust(t, self.table, w_r, v, fine)
        pitched = aero0 >= n * t_req
        # pitched branch: bisection between the pitch of peak torque and 30 deg
        grid = np.deg2rad(np.linspace(0.0, 30.0, 61)).reshape((-1,) + (1,) * v.ndim)
        tq, _, _ = aero_torque_thrust(t, self.table, w_r, v, np.broadcast_to(grid, grid.shape[:1] + v.shape))
        lo = np.take(grid.ravel(), np.argmax(tq, axis=0))
        hi = np.full(v.shape, grid.ravel()[-1])
        # unpitched branch: bisection on rotor speed; both branches share one table lookup
        wlo = np.full(v.shape, 0.05)
        whi = np.full(v.shape, w_rated)
        speeds = np.stack([w_r, w_r])
        winds = np.stack([v, v])
        pitches = np.stack([fine, fine])
        for _ in range(45):
            speeds[1] = 0.5 * (wlo + whi)
            pitches[0] = 0.5 * (lo + hi)
            a, _, _ = aero_torque_thrust(t, self.table, speeds, winds, pitches)
            above = a[0] > n * t_req
            lo = np.where(above, pitches[0], lo)
            hi = np.where(above, hi, pitches[0])
            acc = a[1] > n * gen_torque(speeds[1] * n)
            wlo = np.where(acc, speeds[1], wlo)
            whi = np.where(acc, whi, speeds[1])
        pitch = np.where(pitched, 0.5 * (lo + hi), self._min_pitch)
        omega = np.where(pitched, w_rated, 0.5 * (wlo + whi))
        wg = omega * n
        torque = gen_torque(wg)
        _, thrust, ct = aero_torque_thrust(t, self.table, omega, v, pitch)
        greedy = self.curve.greedy_torque(wg, pitch)
        track = p_dem / (wg * t.generator_efficiency)
        gk = pitch_gain_schedule(c, pitch)
        return {
            "rotor_speed_rad_s": omega,
            "pitch_rad": pitch,
            "gen_torque_nm": torque,
            "power_w": torque * wg * t.generator_efficiency,
            "thrust_n": thrust,
            "ct": ct,
            "pitch_integral": pitch / (gk * c.pitch_ki),
            "saturated": self.curve.saturated(greedy, track, pitch, c.saturation_margin),
        }

    # ------------------------------------------------------------------ partial reset
    def reset_subset(
        self,
        state: FarmState,
        mask: np.ndarray,
        cond: FarmConditions,
        power_demand_w: np.ndarray,
        rngs: list[np.random.Generator] | None = None,
        duration_s: float = 1000.0,
    ) -> FarmState:
        """The batch state with the farms where ``mask`` is true replaced by fresh steady states.

        ``cond``, ``power_demand_w`` and ``rngs`` describe only the masked farms, in order.
        The other farms continue untouched; a farm's future does not depend on its
        neighbours in the batch, so this equals resetting it alone.
        """
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != state.head.shape:
            raise ValueError(f"mask: expected shape {state.head.shape}, got {mask.shape}")
        if mask.all():
            return self.reset(cond, power_demand_w, rngs, duration_s)
        if not mask.any():
            return state
        fresh = self.reset(cond, power_demand_w, rngs, duration_s)
        idx = np.flatnonzero(mask)
        old = state.conditions
        merged = FarmConditions(
            *(np.array(getattr(old, f), copy=True) for f in ("turbine_xy_m", "wind_speed_m_s", "wind_direction_deg", "turbulence_intensity", "fluctuation_intensity"))
        )
        for f in ("turbine_xy_m", "wind_speed_m_s", "wind_direction_deg", "turbulence_intensity", "fluctuation_intensity"):
            getattr(merged, f)[idx] = getattr(cond, f)
        length = max(state.hist_ct.shape[0], fresh.hist_ct.shape[0])
        out = _pad_history(state, length)
        new = _pad_history(fresh, length)
        for name in _PER_FARM_FIELDS:
            arr = np.array(getattr(out, name), copy=True)
            arr[idx] = getattr(new, name)
            setattr(out, name, arr)
        for name in ("hist_ct", "hist_ti"):
            arr = np.array(getattr(out, name), copy=True)
            arr[:, idx] = getattr(new, name)
            setattr(out, name, arr)
        out.conditions = merged
        out.geometry = self._geometry(merged, min_history=length)
        out.hist_ct, out.hist_ti = _pad_rings(out, out.geometry.history_len)
        out.fluct, out.fluct_lane, out.fluct_offset_s = _merge_fluct(state, fresh, idx)
        out.wake_xi = _merge_series(state.wake_xi, fresh.wake_xi, idx, state.power_w.shape)
        phase = out.steps % self.sim.steps_per_wake_tick
        out.aligned = bool(np.all(phase == phase[0]))
        return out

    # ------------------------------------------------------------------ visualisation
    def hub_height_field(self, state: FarmState, farm_index: int, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Wind speed (m/s) at hub height on points (x east, y north) of one farm, now.

        Each upstream turbine's deficit at a point uses the thrust coefficient and
        turbulence intensity that turbine had when the air now at the point left it, read
        from the same wake history as the simulation (so travelling wake fronts show).
        Points upstream of a rotor get no deficit from it. Ambient fluctuations are shown
        as the farm-mean ambient speed.
        """
        b = int(farm_index)
        cond = state.conditions
        x = np.asarray(x_m, dtype=float)
        y = np.asarray(y_m, dtype=float)
        pts = np.stack([x.ravel(), y.ravel()], axis=-1)[None]
        s_p, c_p = wind_frame(pts, cond.wind_direction_deg[b : b + 1])
        s_t, c_t = wind_frame(cond.turbine_xy_m[b : b + 1], cond.wind_direction_deg[b : b + 1])
        dx = s_p[0][None, :] - s_t[0][:, None]  # (N, M)
        dy = c_p[0][None, :] - c_t[0][:, None]
        u = cond.wind_speed_m_s[b]
        u_adv = self.sim.wake.advection_factor * u
        length = state.hist_ct.shape[0]
        lag = np.clip(dx / u_adv / self.sim.wake_dt_s, 0.0, length - 2)
        n0 = np.floor(lag).astype(np.intp)
        f = lag - n0
        j = np.broadcast_to(np.arange(dx.shape[0])[:, None], dx.shape)
        i0 = (state.head[b] - n0) % length
        i1 = (i0 - 1) % length
        ct = (1 - f) * state.hist_ct[i0, b, j] + f * state.hist_ct[i1, b, j]
        ti = (1 - f) * state.hist_ti[i0, b, j] + f * state.hist_ti[i1, b, j]
        d = self.sim.turbine.rotor_diameter_m
        valid = dx > 1.0
        dxv = np.where(valid, dx, d)
        deficit = wk.gauss_deficit(self.sim.wake, ct.ravel(), ti.ravel(), dxv.ravel(), (dy.ravel() ** 2)[:, None], d)[:, 0]
        deficit = np.where(valid.ravel(), deficit, 0.0).reshape(dx.shape)
        return (u * (1.0 - np.sqrt(np.sum(deficit**2, axis=0)))).reshape(x.shape)


_PER_FARM_FIELDS = (
    "time_s", "steps", "rotor_speed_rad_s", "gen_speed_filt_rad_s", "gen_torque_nm", "pitch_rad",
    "pitch_integral", "est_rotor_speed_rad_s", "est_integral_m_s", "wind_speed_est_m_s", "power_demand_w",
    "power_w", "thrust_n", "ct", "saturated", "wind_speed_m_s", "available_power_w", "wind_factor_prev",
    "wind_factor_next", "ti_now", "ti_next", "head", "wind_tick", "wind_rate",
    "ambient_m_s", "wake_sigma_m_s",
)


def _unrolled(ring: np.ndarray, head: np.ndarray, length: int) -> np.ndarray:
    """Ring buffers (L, B, N) reordered oldest to newest and padded at the old end to ``length``."""
    l0 = ring.shape[0]
    order = (head[None, :] + 1 + np.arange(l0)[:, None]) % l0  # (L, B)
    lin = np.take_along_axis(ring, order[:, :, None], axis=0)
    if length > l0:
        lin = np.concatenate([np.repeat(lin[:1], length - l0, axis=0), lin], axis=0)
    return lin


def _pad_history(state: FarmState, length: int) -> FarmState:
    """A shallow copy of ``state`` whose wake rings are unrolled to ``length`` (head at the end)."""
    from copy import copy

    out = copy(state)
    out.hist_ct = _unrolled(state.hist_ct, state.head, length)
    out.hist_ti = _unrolled(state.hist_ti, state.head, length)
    out.head = np.full_like(state.head, length - 1)
    return out


def _pad_rings(state: FarmState, length: int) -> tuple[np.ndarray, np.ndarray]:
    if state.hist_ct.shape[0] == length:
        return state.hist_ct, state.hist_ti
    padded = _pad_history(state, length)
    state.head = padded.head
    return padded.hist_ct, padded.hist_ti


def _merge_series(old: np.ndarray | None, new: np.ndarray | None, idx: np.ndarray, shape) -> np.ndarray | None:
    """Time-major per-rotor series (S, B, N) of kept farms with those of freshly reset ones."""
    if old is None and new is None:
        return None
    old = np.zeros((2,) + shape) if old is None else old
    new = np.zeros((2, idx.size, shape[1])) if new is None else new
    s = max(old.shape[0], new.shape[0])
    out = np.pad(old, ((0, s - old.shape[0]), (0, 0), (0, 0)), mode="edge")
    out[:, idx] = np.pad(new, ((0, s - new.shape[0]), (0, 0), (0, 0)), mode="edge")
    return out


def _merge_fluct(old: FarmState, new: FarmState, idx: np.ndarray):
    """Combine the inflow fluctuation series of kept and freshly reset farms."""
    if old.fluct is None and new.fluct is None:
        return None, None, None
    bsz, nt = old.power_w.shape
    parts = []
    for st, n in ((old, bsz), (new, idx.size)):
        if st.fluct is None:
            parts.append((np.zeros((n, 1, 2)), np.zeros((n, nt), dtype=np.int64), np.zeros((n, nt))))
        else:
            lanes_ = st.fluct.shape[1]
            parts.append((st.fluct, st.fluct_lane - (np.arange(n) * lanes_)[:, None], st.fluct_offset_s))
    lanes_max = max(p[0].shape[1] for p in parts)
    samples = max(p[0].shape[2] for p in parts)

    def fit(a: np.ndarray) -> np.ndarray:
        return np.pad(a, ((0, 0), (0, lanes_max - a.shape[1]), (0, samples - a.shape[2])), mode="edge")

    series = fit(parts[0][0]).copy()
    local = parts[0][1].copy()
    offset = parts[0][2].copy()
    series[idx] = fit(parts[1][0])
    local[idx] = parts[1][1]
    offset[idx] = parts[1][2]
    return series, np.arange(bsz)[:, None] * lanes_max + local, offset
