"""Rotor-effective wind speed estimator and available power.

Immersion-and-invariance (I&I) estimator of Ortega, Mancilla-David and Jaramillo (2011),
"A globally convergent wind speed estimator for wind turbine systems", in the discrete
form of Liu, Pamososuryo, Ferrari and van Wingerden (IEEE L-CSS 2021): integrate the
drivetrain torque balance with the *estimated* wind speed, and correct the estimate by a
proportional-integral action on the rotor-speed error e = w - w_hat,
``v_hat = gamma e + beta int(e)``.

Linearised, the error obeys x'' + (K_v gamma / J) x' + (K_v beta / J) x = (K_v / J) v with
x = int(e) and K_v = dT_aero/dv. With K_v / J of about 0.015 to 0.03 1/(m s) on the NREL 5 MW
around rated, the defaults give a natural frequency of 0.5 to 0.7 rad/s, well damped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .turbine import AeroTable, TurbineParams


@dataclass(frozen=True)
class EstimatorParams:
    """I&I gains: gamma in (m/s)/(rad/s), beta in (m/s)/rad; estimate clipped to a range."""

    gamma: float = 35.0
    beta: float = 12.5
    min_wind_m_s: float = 1.0
    max_wind_m_s: float = 40.0


def estimator_step(
    turbine: TurbineParams,
    table: AeroTable,
    est: EstimatorParams,
    est_rotor_speed: np.ndarray,
    est_integral: np.ndarray,
    wind_est_m_s: np.ndarray,
    rotor_speed: np.ndarray,
    gen_torque_nm: np.ndarray,
    pitch_rad: np.ndarray,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One estimator update from measured rotor speed, generator torque and pitch.

    The torque balance is predicted with the previous step's estimate ``wind_est_m_s``
    (forward Euler), then the estimate is corrected by the new rotor-speed error.
    Returns the new (estimated rotor speed, integral state beta*int(e), wind speed estimate).
    """
    cp = table.lookup_cp(rotor_speed * (turbine.rotor_radius_m / wind_est_m_s), pitch_rad)
    q = 0.5 * turbine.air_density_kg_m3 * turbine.rotor_area_m2
    aero = q * (wind_est_m_s * wind_est_m_s * wind_est_m_s) * cp / rotor_speed
    est_rotor_speed = est_rotor_speed + dt_s / turbine.drivetrain_inertia_kg_m2 * (
        aero - turbine.gearbox_ratio * gen_torque_nm
    )
    e = rotor_speed - est_rotor_speed
    est_integral = est_integral + (est.beta * dt_s) * e
    v_hat = np.minimum(np.maximum(est_integral + est.gamma * e, est.min_wind_m_s), est.max_wind_m_s)
    return est_rotor_speed, est_integral, v_hat


def available_power_w(turbine: TurbineParams, table: AeroTable, wind_speed_m_s: np.ndarray) -> np.ndarray:
    """Electrical power available in the wind (paper, section IV-B).

    ``min(eta 0.5 rho pi R^2 v^3 Cp_max, P_rated)``. The paper's formula has no generator
    efficiency; we include it so that available power is comparable with measured
    (electrical) power.
    """
    coef = turbine.generator_efficiency * 0.5 * turbine.air_density_kg_m3 * turbine.rotor_area_m2 * table.cp_max
    return np.minimum(coef * (wind_speed_m_s * wind_speed_m_s * wind_speed_m_s), turbine.rated_power_w)
