"""Each turbine's own controller: Jonkman's baseline torque and pitch laws with power tracking.

Torque: the Jonkman (2009, section 7.1) variable-speed law (regions 1, 1.5, 2, 2.5, 3) is the
*greedy* torque; the paper (Gonzalez Silva et al. 2021, eqs. 1 and 3) tracks a power demand
with ``T_gen = min(T_greedy(w), P_dem / (w eta))`` and limits the torque rate to 15 kN m/s.
Pitch: Jonkman's gain-scheduled PI on the filtered generator speed error to rated speed, with
angle and rate limits and the integrator clamped by the angle limits (section 7.2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .turbine import RPM_TO_RAD_S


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


@dataclass(frozen=True)
class TorqueCurve:
    """Break points of Jonkman's greedy torque curve, derived from :class:`ControllerParams`."""

    k: float
    r15_start: float
    r15_slope: float
    r25_sync: float
    r25_slope: float
    rated_speed: float
    rated_power: float
    r3_min_pitch_rad: float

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
            r3_min_pitch_rad=np.deg2rad(c.region3_min_pitch_deg),
        )

    def greedy_torque(self, gen_speed: np.ndarray, pitch_rad: np.ndarray) -> np.ndarray:
        """Jonkman's baseline generator torque (N m) at the given filtered generator speed.

        The piecewise curve is written as nested min/max of its pieces: region 1.5's line
        lies below the quadratic before region 2 and above after it, region 2.5's line the
        other way round, and region 3's constant power caps both.
        """
        w = np.maximum(gen_speed, 1e-3)
        t = np.minimum(self.r15_slope * (w - self.r15_start), self.k * w * w)
        t = np.maximum(np.maximum(t, self.r25_slope * (w - self.r25_sync)), 0.0)
        t3 = self.rated_power / w
        return np.where(pitch_rad >= self.r3_min_pitch_rad, t3, np.minimum(t, t3))


    def saturated(self, greedy: np.ndarray, track: np.ndarray, pitch_rad: np.ndarray, margin: float) -> np.ndarray:
        """The turbine cannot deliver its demand: the greedy branch of the min is active
        (P_dem > P_greedy, with a relative ``margin``) and pitch is below region 3's threshold."""
        return (greedy * (1.0 + margin) < track) & (pitch_rad < self.r3_min_pitch_rad)


def pitch_gain_schedule(c: ControllerParams, pitch_rad: np.ndarray) -> np.ndarray:
    """Jonkman's gain-scheduling factor 1 / (1 + theta / theta_K)."""
    return 1.0 / (1.0 + pitch_rad / np.deg2rad(c.pitch_gain_knee_deg))
