"""The equal-thrust split with fast zero-sum thrust feedback (``teq_tfb``).

``teq_ccl_ff`` balances the turbines' *steady* thrusts; what it leaves is fast. On the
validation scenarios the spread of its 60 s mean thrusts is about 1 kN of its 6 to 19 kN,
and the spread's variance sits at 0.2 to 1 rad/s: turbulence driving each turbine's
pitch-speed loop, whose thrust response to a power demand, identified on our turbines at
11.5 to 17 m/s, is K (1 + z s + q s^2) w^2 / ((s^2 + 2 zeta w s + w^2)(1 + p s)) with
w = 0.38 to 0.45 rad/s, zeta = 0.31 to 0.70 and p = 0.78 to 0.83 s, a peak 1.3 to 1.5 times
its DC gain K near 0.4 rad/s, and K equal to the steady maps' slope dF/dP within 0.1 %.
This policy adds a feedback on the measured thrusts to the split, each step:

1. **Zero-sum move.** Among the turbines that can follow (:func:`~baselines.base.cannot_follow`),
   each demand moves by g_i C(z) (F_mean - F_i), F_mean their mean thrust; the moves are then
   made to sum to zero (the larger side scaled down), so the farm's command is unchanged.
2. **Gain scheduled on the thrust's sensitivity.** g_i = kappa / (dF/dP)_i, read from the
   steady maps at the turbine's estimated wind and demand (:class:`ThrustSlopeMap`), so every
   turbine's loop has the same gain kappa: near saturation dF/dP grows to 0.2 to 0.3 N/W
   (three times its value above rated) and a fixed gain there over-reacts; past the greedy
   point it is 0 and so is the gain. Below ``min_slope_n_per_w`` the gain tapers to zero.
3. **Gain scheduled on headroom.** g_i falls linearly to zero as the turbine's headroom to
   ``cap_fraction`` x its estimated available power falls below ``headroom_w``, and no move
   takes a demand above that cap: the policy never asks a turbine for more than its
   estimated available power.
4. **Lead compensation.** C(z) is the bilinear discretisation of (1 + s / w_z) / (1 + s / w_p).
   Proportional feedback alone crosses over near 1.5 rad/s, where the plant's phase is about
   -125 deg plus the step's own delay: the waterbed puts the spread it removes at 0.2 to 1 rad/s
   back at 1 to 2 rad/s, with pitch travel. The lead's phase moves that peak above the band
   where the disturbance lives.
5. **Within the torque rate limit.** The whole demand is kept within +-``rate_fraction`` x the
   power change the torque rate limit allows in one step (about 174 kW at rated speed) of each
   turbine's modelled power, what is cut being given to turbines with room (a fast, zero-sum
   move one turbine cannot follow is a farm tracking error); the compensation loop's
   anti-windup (:class:`~baselines.teq_ccl_aw.RateLimitedCompensationLoop`) counts what the band
   cuts as rate-limited shortfall.
6. **A delay margin.** Every turbine measurement of the observation may be late (SCADA). The
   policy knows its own demands, and the observation's applied demand is their echo:
   :class:`EchoDelay` finds the lag at which they match. The loop gain falls linearly with
   that delay, to zero at ``delay_margin_s``: measured on ``val_easy`` with the measurements
   0.1 to 1 s late, the best gain falls from 2 to 1 at 0.3 to 0.5 s, and at 1 s (``val_field``'s
   SCADA) no gain, and no predictor we tried (a Smith predictor on the identified thrust model,
   with and without extrapolating the delayed disturbance), reduced the spread: what the
   feedback would act on has changed by the time it acts (the spread lives at 0.2 to 1 rad/s).
   With the gain at zero the policy is ``teq_ccl_aw``, to the bit.

The tuned values (class attributes) and what they were tuned on: ``docs/baselines.md`` and
``configs/tuning/teq_tfb.yaml`` (``python -m apc_env.app.tune_baselines``).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from apc_env.core import FarmModel, SimParams

from .base import cannot_follow, in_service
from .steady_maps import WIND_GRID_M_S
from .teq_ccl import TeqCCLFFPolicy
from .teq_ccl_aw import RateLimitedCompensationLoop
from .tfb_kernel import FeedbackInputs, FeedbackParams, feedback

SLOPE_POWER_POINTS = 101
"""Demanded powers of the slope table, evenly from 0 to rated."""


class ThrustSlopeMap:
    """dF/dP (N/W) of a turbine's steady thrust at (wind, demanded power), from the core's steady solver.

    Central differences along P of F(v, P) on the steady maps' wind grid; 0 where the demand is
    above what the wind gives (the steady solver's saturation flag): there the thrust no
    longer follows the demand. Bilinear between grid points.
    """

    def __init__(self, sim: SimParams | None = None) -> None:
        model = FarmModel(sim or SimParams())
        self.rated_power_w = model.sim.turbine.rated_power_w
        self.power_grid_w = np.linspace(0.0, self.rated_power_w, SLOPE_POWER_POINTS)
        v, p = np.meshgrid(WIND_GRID_M_S, self.power_grid_w, indexing="ij")
        op = model.steady_operating_point(v, p)
        slope = np.gradient(op["thrust_n"], self.power_grid_w, axis=1)
        self.slope_n_per_w = np.where(op["saturated"], 0.0, slope)  # (V, P)

    def at(self, wind_m_s: np.ndarray, power_w: np.ndarray) -> np.ndarray:
        """dF/dP at each (wind, power), arrays of one shape."""
        dv = WIND_GRID_M_S[1] - WIND_GRID_M_S[0]
        pv = (np.clip(wind_m_s, WIND_GRID_M_S[0], WIND_GRID_M_S[-1]) - WIND_GRID_M_S[0]) / dv
        iv = np.minimum(pv.astype(np.intp), WIND_GRID_M_S.size - 2)
        a = pv - iv
        dp = self.power_grid_w[1] - self.power_grid_w[0]
        pp = np.clip(power_w, 0.0, self.rated_power_w) / dp
        ip = np.minimum(pp.astype(np.intp), self.power_grid_w.size - 2)
        b = pp - ip
        s = self.slope_n_per_w
        return ((1 - a) * (1 - b) * s[iv, ip] + a * (1 - b) * s[iv + 1, ip]
                + (1 - a) * b * s[iv, ip + 1] + a * b * s[iv + 1, ip + 1])


@lru_cache(maxsize=4)
def thrust_slope_map(sim: SimParams | None = None) -> ThrustSlopeMap:
    """The slope map of the default turbine (built once per process)."""
    return ThrustSlopeMap(sim)


def zero_sum(move: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """(B, N) moves clipped to [low, high] (low <= 0 <= high) whose rows sum to zero: the larger side scaled down."""
    m = np.clip(move, low, high)
    up = np.where(m > 0, m, 0.0).sum(axis=1, keepdims=True)
    down = -np.where(m < 0, m, 0.0).sum(axis=1, keepdims=True)
    both = np.minimum(up, down)
    f_up = np.where(up > 0, both / np.where(up > 0, up, 1.0), 0.0)
    f_down = np.where(down > 0, both / np.where(down > 0, down, 1.0), 0.0)
    return np.where(m > 0, m * f_up, m * f_down)


def within_band(demand: np.ndarray, low: np.ndarray, high: np.ndarray, movable: np.ndarray) -> np.ndarray:
    """(B, N) demands clipped to [low, high], what the clip took from the row's sum given back where there is room.

    The room of the ``movable`` turbines is used in proportion to each one's room, up to all
    of it; a sum the band cannot hold stays short (the turbines could not deliver it either).
    """
    clipped = np.clip(demand, low, high)
    deficit = (demand - clipped).sum(axis=1, keepdims=True)
    up = np.where(movable, high - clipped, 0.0)
    down = np.where(movable, clipped - low, 0.0)
    s_up, s_down = up.sum(axis=1, keepdims=True), down.sum(axis=1, keepdims=True)
    add_up = up * np.minimum(deficit / np.where(s_up > 0, s_up, 1.0), 1.0)
    add_down = down * np.minimum(-deficit / np.where(s_down > 0, s_down, 1.0), 1.0)
    return clipped + np.where(deficit > 0, add_up, np.where(deficit < 0, -add_down, 0.0))


class EchoDelay:
    """The SCADA delay of the turbine measurements, in control steps, from the echo of the policy's own demands.

    The observation's applied demand (``power_demand_w``) is the demand the policy sent,
    clipped to [0, rated], D steps late (float32: equal to well under 2 W). Each step the
    demands of the last ``window`` steps (newest first: row L holds the demand of L + 1 steps
    ago) are compared with it over the turbines in service:
    a lag at which at least half of them match, and no other lag with half as many, is the
    delay; while the demands do not move (every lag matches) the last estimate stands; when
    no lag in the window matches, the delay is longer than the window (``window``).
    """

    TOLERANCE_W = 2.0

    def __init__(self, window: int) -> None:
        self.window = int(window)

    def update(self, delay: np.ndarray, history_w: np.ndarray, step: np.ndarray, meas: dict[str, np.ndarray]) -> np.ndarray:
        """(B,) delays. ``history_w`` (B, W, N): the applied demands, row L from L + 1 steps ago; ``step`` (B,) this step."""
        w = self.window
        lags = np.arange(w)
        on = in_service(meas)
        match = (np.abs(history_w - meas["power_demand_w"][:, None, :]) < self.TOLERANCE_W) & on[:, None, :]
        count = np.where(lags[None] <= step[:, None] - 1, match.sum(axis=2), 0)
        best = np.argmax(count, axis=1)
        rows = np.arange(count.shape[0])
        top = count[rows, best]
        others = count.copy()
        others[rows, best] = -1
        runner_up = others.max(axis=1)
        enough = top >= np.maximum(1, 0.5 * on.sum(axis=1))
        unique = enough & (runner_up < 0.5 * top)
        none = ~enough & (step >= w + 1)
        return np.where(unique, best, np.where(none, w, delay)).astype(np.int64)


class TeqTFBPolicy(TeqCCLFFPolicy):
    """``teq_ccl_aw`` plus lead-compensated zero-sum thrust feedback, scheduled on dF/dP and headroom."""

    name = "teq_tfb"
    loop_gain = 1.5
    """kappa: the thrust loop's gain, g_i (dF/dP)_i, dimensionless."""
    lead_zero_rad_s = 0.25
    """w_z of the lead (1 + s / w_z) / (1 + s / w_p)."""
    lead_pole_rad_s = 8.0
    """w_p of the lead."""
    rate_fraction = 1.0
    """The demand band: this fraction of the one-step power change the torque rate limit allows."""
    cap_fraction = 1.0
    """No move takes a demand above this fraction of the turbine's estimated available power."""
    headroom_w = 0.0
    """The gain falls linearly to zero as the headroom to the cap falls below this (0: no taper)."""
    min_slope_n_per_w = 0.05
    """Below this dF/dP the gain kappa dF/dP / max(dF/dP, this)^2 tapers to zero."""
    delay_margin_s = 0.8
    """The loop gain falls linearly with the identified SCADA delay, to zero at this delay (s)."""
    tunable = ("loop_gain", "lead_zero_rad_s", "lead_pole_rad_s", "rate_fraction", "cap_fraction", "headroom_w",
               "min_slope_n_per_w", "delay_margin_s")
    """The parameters ``TeqTFBPolicy(layout, **params)`` accepts (the tuning grid's keys)."""
    echo_window = 31
    """Steps of demand history the delay is identified from (delays up to 3 s at 0.1 s)."""

    def __init__(self, layout, **params: float) -> None:
        super().__init__(layout)
        for key, value in params.items():
            if key not in self.tunable:
                raise ValueError(f"teq_tfb: unknown parameter {key!r}; tunable: {', '.join(self.tunable)}")
            setattr(self, key, float(value))
        positive = ("lead_zero_rad_s", "lead_pole_rad_s", "rate_fraction", "cap_fraction", "min_slope_n_per_w",
                    "delay_margin_s")
        for key in positive:
            if not getattr(self, key) > 0.0:
                raise ValueError(f"teq_tfb: {key} must be positive, got {getattr(self, key)}")
        for key in ("loop_gain", "headroom_w"):
            if not getattr(self, key) >= 0.0:
                raise ValueError(f"teq_tfb: {key} must be at least 0, got {getattr(self, key)}")
        if self.cap_fraction > 1.0:
            raise ValueError(f"teq_tfb: cap_fraction must be at most 1 (never above the available power), got {self.cap_fraction}")
        n = self.n_turbines
        self.loop = RateLimitedCompensationLoop(n, self.control_dt_s, self.rated_power_w)
        self.slopes = thrust_slope_map()
        self.echo = EchoDelay(self.echo_window)
        c = 2.0 / self.control_dt_s  # bilinear (Tustin) transform of the lead
        a0 = 1.0 + c / self.lead_pole_rad_s
        self.lead = ((1.0 + c / self.lead_zero_rad_s) / a0, (1.0 - c / self.lead_zero_rad_s) / a0,
                     (1.0 - c / self.lead_pole_rad_s) / a0)
        layout_ = [("u_p", 1), ("started", 1), ("step", 1), ("delay", 1), ("power", n), ("intended", n),
                   ("applied", n), ("error", n), ("lead", n), ("history", self.echo_window * n)]
        self.slices: dict[str, slice] = {}
        offset = 0
        for key, size in layout_:
            self.slices[key] = slice(offset, offset + size)
            offset += size
        self.state_size = offset
        assert [self.slices[k].start for k in ("power", "intended", "applied", "error", "lead", "history")] == \
            [4 + i * n for i in range(6)], "tfb_kernel.feedback reads this state layout"
        self._params = FeedbackParams(
            float(self.rated_power_w), float(self.control_dt_s), self.loop_gain, *self.lead, self.cap_fraction,
            self.headroom_w, self.min_slope_n_per_w, self.delay_margin_s, EchoDelay.TOLERANCE_W,
            np.ascontiguousarray(WIND_GRID_M_S, dtype=np.float64), self.slopes.power_grid_w,
            np.ascontiguousarray(self.slopes.slope_n_per_w))

    def dispatch(self, meas, state):
        """:meth:`dispatch_numpy` with everything after the split compiled (:func:`baselines.tfb_kernel.feedback`),
        to the bit: the compensation loop and the split as there, the feedback farm by farm."""
        n = self.n_turbines
        fresh = state[:, 1] == 0.0
        on = in_service(meas)
        command_prev = np.where(on, state[:, self.slices["intended"]], 0.0).sum(axis=1)
        u_p, power = self.loop.update(state[:, 0], state[:, self.slices["power"]], state[:, self.slices["applied"]],
                                      command_prev, fresh, meas)
        share = self.split(meas["farm_reference_next_w"] + n * u_p, meas)
        x = FeedbackInputs(share, power, u_p, self.rate_fraction * self.loop.power_step_w(meas), meas["thrust_n"],
                           meas["available_power_w"], meas["wind_speed_est_m_s"], meas["power_demand_w"],
                           meas["saturated"], on, meas["signal_started"], state)
        demand, out = np.empty(share.shape), np.empty(state.shape)
        feedback(self._params, x, self.echo_window, demand, out)
        return demand, out

    def dispatch_numpy(self, meas, state):
        """The reference: the whole step in numpy (what :meth:`dispatch` computes, to the bit)."""
        n, w = self.n_turbines, self.echo_window
        s = {k: state[:, sl] for k, sl in self.slices.items()}
        b = state.shape[0]
        fresh = s["started"][:, 0] == 0.0
        step = s["step"][:, 0].astype(np.int64)
        on = in_service(meas)
        command_prev = np.where(on, s["intended"], 0.0).sum(axis=1)  # what last step's demands were to deliver
        u_p, power = self.loop.update(s["u_p"][:, 0], s["power"], s["applied"], command_prev, fresh, meas)
        history = s["history"].reshape(b, w, n)
        delay = self.echo.update(s["delay"][:, 0].astype(np.int64), history, step, meas)
        command = meas["farm_reference_next_w"] + n * u_p
        share = self.split(command, meas)
        # the feedback: lead-compensated thrust error to the mean of the turbines that can follow
        free = ~cannot_follow(meas, self.rated_power_w)
        thrust = meas["thrust_n"]
        mean = (thrust * free).sum(axis=1, keepdims=True) / np.maximum(free.sum(axis=1, keepdims=True), 1)
        error = mean - thrust
        b0, b1, a1 = self.lead
        prev_error = np.where(fresh[:, None], error, s["error"])
        prev_lead = np.where(fresh[:, None], error, s["lead"])
        lead = b0 * error + b1 * prev_error - a1 * prev_lead
        cap = np.maximum(self.cap_fraction * meas["available_power_w"], 0.0)
        headroom = np.maximum(cap - share, 0.0)
        slope = self.slopes.at(meas["wind_speed_est_m_s"], share)
        delay_s = delay * self.control_dt_s
        kappa = self.loop_gain * np.maximum(1.0 - delay_s / self.delay_margin_s, 0.0)  # the delay margin
        gain = kappa[:, None] * slope / np.maximum(slope, self.min_slope_n_per_w) ** 2
        if self.headroom_w > 0.0:
            gain = gain * np.minimum(headroom / self.headroom_w, 1.0)
        enabled = (meas["signal_started"] & (kappa > 0.0))[:, None]
        acting = free & enabled
        move = zero_sum(np.where(acting, gain * lead, 0.0), np.where(acting, -share, 0.0), np.where(acting, headroom, 0.0))
        target = share + move
        # the band of what the torque rate limit lets each turbine deliver next step
        r = self.rate_fraction * self.loop.power_step_w(meas)
        model = np.where(fresh[:, None], target, power)
        low = np.where(on, np.maximum(model - r, 0.0), 0.0)
        high = np.where(on, np.maximum(np.minimum(model + r, np.maximum(cap, share)), low), 0.0)
        banded = within_band(np.where(on, target, 0.0), low, high, on & free)
        demand = np.where(enabled & on, banded, target)
        applied = np.clip(demand, 0.0, self.rated_power_w)  # what the env applies
        out = np.concatenate([
            u_p[:, None], np.ones((b, 1)), (step + 1)[:, None], delay[:, None], np.where(fresh[:, None], applied, power),
            np.clip(target, 0.0, self.rated_power_w), applied, error, lead,
            applied, s["history"][:, : (w - 1) * n],  # the history shifted by one step, newest first
        ], axis=1)
        return demand, out

    def record_applied(self, state, applied_w, rows, first):
        n = self.n_turbines
        out = np.array(state, copy=True)
        applied = np.clip(applied_w, 0.0, self.rated_power_w)
        for key in ("applied", "history"):  # the history's newest row is this step's applied demand
            sl = slice(self.slices[key].start, self.slices[key].start + n)
            out[:, sl] = np.where(rows[:, None], applied, out[:, sl])
        sl = self.slices["power"]
        out[:, sl] = np.where((rows & first)[:, None], applied, out[:, sl])  # the model starts where the demand is
        return out
