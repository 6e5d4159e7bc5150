"""Each turbine's own controller: Jonkman's baseline torque and pitch laws with power tracking.

Torque: the Jonkman (2009, section 7.1) variable-speed law (regions 1, 1.5, 2, 2.5, 3) is the
*greedy* torque; the paper (Gonzalez Silva et al. 2021, eqs. 1 and 3) tracks a power demand
with ``T_gen = min(T_greedy(w), P_dem / (w eta))`` and limits the torque rate to 15 kN m/s.
Pitch: Jonkman's gain-scheduled PI on the filtered generator speed error to rated speed, with
angle and rate limits and the integrator clamped by the angle limits (section 7.2).

This module is the one owner of both laws. Each is a generic function (see
:mod:`apc_env.core.ufuncs`): the numpy step and the steady solver call it on arrays, the
compiled kernels call its numba twin on scalars.
"""

from __future__ import annotations

import math

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .turbine import RPM_TO_RAD_S
from .ufuncs import generic, select


@dataclass(frozen=True)
class ControllerParams:
    """Controller constants (generator side, SI). Defaults: NREL 5 MW baseline (Jonkman 2009)."""

    region2_gain_nm_per_rad2_s2: float = 2.332287
    region15_start_rpm: float = 670.0
    region2_start_rpm: float = 871.0
    region25_slip_pct: float = 10.0
    vs_rated_gen_speed_rpm: float = 1161.963  # VS_RtGnSp: where region 3 torque begins
    vs_rated_mech_power_w: float = 5_296_610.0  # VS_RtPwr
    region3_min_pitch_deg: float = 1.0  # VS_Rgn3MP
    max_torque_nm: float = 47_402.91
    max_torque_rate_nm_s: float = 15_000.0
    speed_filter_corner_rad_s: float = 1.570796
    rated_gen_speed_rpm: float = 1173.7  # pitch controller set point
    pitch_kp_s: float = 0.01882681
    pitch_ki: float = 0.008068634
    pitch_gain_knee_deg: float = 6.302336
    min_pitch_deg: float = 0.0
    max_pitch_deg: float = 90.0
    max_pitch_rate_deg_s: float = 8.0
    saturation_margin: float = 1e-3  # relative margin on P_dem > P_greedy for the flag

    @property
    def rated_gen_speed_rad_s(self) -> float:
        return self.rated_gen_speed_rpm * RPM_TO_RAD_S

    def speed_filter_alpha(self, dt_s: float) -> float:
        """The generator-speed filter's gain per step of ``dt_s``: 1 - exp(-dt omega_c), the recursive first-order
        low-pass of Jonkman's controller (w_f <- w_f + gain (w - w_f)). The C library's exp (``math.exp``, the bits of
        :func:`apc_env.core.ufuncs.exp` on every CPU); the core and the baselines that model the filter
        take it here."""
        return 1.0 - math.exp(-dt_s * self.speed_filter_corner_rad_s)


class TorqueCurve(NamedTuple):
    """Break points of Jonkman's greedy torque curve and the tracking law's cap (SI).

    A NamedTuple so that the compiled kernels can carry it as well as numpy.
    """

    k: float
    r15_start: float
    r15_slope: float
    r25_sync: float
    r25_slope: float
    rated_speed: float
    rated_power: float
    r3_min_pitch_rad: float
    max_torque_nm: float

    @classmethod
    def from_params(cls, c: ControllerParams) -> "TorqueCurve":
        r15 = c.region15_start_rpm * RPM_TO_RAD_S
        r2 = c.region2_start_rpm * RPM_TO_RAD_S
        rated = c.vs_rated_gen_speed_rpm * RPM_TO_RAD_S
        sync = rated / (1.0 + 0.01 * c.region25_slip_pct)
        k = c.region2_gain_nm_per_rad2_s2
        return cls(
            k=k,
            r15_start=r15,
            r15_slope=k * r2**2 / (r2 - r15),
            r25_sync=sync,
            r25_slope=(c.vs_rated_mech_power_w / rated) / (rated - sync),
            rated_speed=rated,
            rated_power=c.vs_rated_mech_power_w,
            r3_min_pitch_rad=float(np.deg2rad(c.region3_min_pitch_deg)),
            max_torque_nm=c.max_torque_nm,
        )


class PitchLaw(NamedTuple):
    """Gains and limits of the pitch PI for one physics substep of ``dt_s``."""

    kp_s: float
    ki: float
    knee_rad: float
    min_pitch_rad: float
    max_pitch_rad: float
    max_step_rad: float
    rated_gen_speed_rad_s: float
    dt_s: float

    @classmethod
    def from_params(cls, c: ControllerParams, dt_s: float) -> "PitchLaw":
        return cls(
            kp_s=c.pitch_kp_s,
            ki=c.pitch_ki,
            knee_rad=float(np.deg2rad(c.pitch_gain_knee_deg)),
            min_pitch_rad=float(np.deg2rad(c.min_pitch_deg)),
            max_pitch_rad=float(np.deg2rad(c.max_pitch_deg)),
            max_step_rad=float(np.deg2rad(c.max_pitch_rate_deg_s)) * dt_s,
            rated_gen_speed_rad_s=c.rated_gen_speed_rad_s,
            dt_s=dt_s,
        )


@generic
def greedy_torque_nm(curve: TorqueCurve, gen_speed, pitch_rad):
    """Jonkman's baseline generator torque (N m) at the given filtered generator speed.

    The piecewise curve is written as nested min/max of its pieces: region 1.5's line
    lies below the quadratic before region 2 and above after it, region 2.5's line the
    other way round, and region 3's constant power caps both.
    """
    w = np.maximum(gen_speed, 1e-3)
    t = np.minimum(curve.r15_slope * (w - curve.r15_start), curve.k * w * w)
    t = np.maximum(np.maximum(t, curve.r25_slope * (w - curve.r25_sync)), 0.0)
    t3 = curve.rated_power / w
    return select(pitch_rad >= curve.r3_min_pitch_rad, t3, np.minimum(t, t3))


@generic
def torque_command_nm(curve: TorqueCurve, gen_speed, pitch_rad, power_over_eta_w):
    """The paper's tracking law ``min(T_greedy(w), P_dem / (eta w))``, capped at the maximum torque.

    Returns (command, greedy torque, tracking torque); the last two feed the saturation flag.
    """
    greedy = greedy_torque_nm(curve, gen_speed, pitch_rad)
    track = power_over_eta_w / gen_speed
    return np.minimum(np.minimum(greedy, track), curve.max_torque_nm), greedy, track


@generic
def rate_limited(previous, command, max_step):
    """``previous`` moved towards ``command`` by at most ``max_step``."""
    return previous + np.minimum(np.maximum(command - previous, -max_step), max_step)


@generic
def saturated(curve: TorqueCurve, greedy_nm, track_nm, pitch_rad, margin: float):
    """The turbine cannot deliver its demand: the greedy branch of the min is active
    (P_dem > P_greedy, with a relative ``margin``) and pitch is below region 3's threshold."""
    return (greedy_nm * (1.0 + margin) < track_nm) & (pitch_rad < curve.r3_min_pitch_rad)


@generic
def pitch_gain_schedule(pitch_rad, knee_rad: float):
    """Jonkman's gain-scheduling factor 1 / (1 + theta / theta_K)."""
    return 1.0 / (1.0 + pitch_rad / knee_rad)


@generic
def pitch_step(law: PitchLaw, pitch_rad, integral, gen_speed_filt):
    """One substep of the gain-scheduled pitch PI: (new pitch, new integral of the speed error).

    The integrator is clamped so that its term alone stays within the pitch limits; the
    command is clipped to the limits and the pitch moves towards it at the rate limit.
    """
    err = gen_speed_filt - law.rated_gen_speed_rad_s
    gk = pitch_gain_schedule(pitch_rad, law.knee_rad)
    gki = gk * law.ki
    integral = np.minimum(np.maximum(integral + err * law.dt_s, law.min_pitch_rad / gki), law.max_pitch_rad / gki)
    cmd = np.minimum(np.maximum(gk * (law.kp_s * err) + gki * integral, law.min_pitch_rad), law.max_pitch_rad)
    return rate_limited(pitch_rad, cmd, law.max_step_rad), integral


@generic
def steady_pitch_integral(law: PitchLaw, pitch_rad):
    """The integrator state that holds ``pitch_rad`` with zero speed error."""
    return pitch_rad / (pitch_gain_schedule(pitch_rad, law.knee_rad) * law.ki)
