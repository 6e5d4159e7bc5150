"""NREL 5 MW reference turbine: parameters, Cp/Ct tables and the rigid drivetrain.

Parameters from Jonkman, Butterfield, Musial and Scott (2009), *Definition of a 5-MW
Reference Wind Turbine for Offshore System Development*, NREL/TP-500-38060, tables 1-1,
5-1 and 7-1. Rotor performance tables from the ROSCO toolbox (NREL, Apache-2.0), file
``data/nrel5mw/Cp_Ct_Cq.NREL5MW.txt``.

The numpy lookups work on arrays of any shape (the farm core passes ``(B, N)`` arrays);
:func:`cp_ct_at` is the same bilinear lookup for one rotor, which the compiled kernels call.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from typing import NamedTuple

import numpy as np

from .ufuncs import generic

RPM_TO_RAD_S = 2.0 * np.pi / 60.0


@dataclass(frozen=True)
class TurbineParams:
    """Physical constants of one turbine (SI units).

    Defaults are the NREL 5 MW reference turbine (Jonkman et al. 2009).
    """

    rotor_radius_m: float = 63.0
    hub_height_m: float = 90.0
    rated_power_w: float = 5.0e6
    generator_efficiency: float = 0.944
    gearbox_ratio: float = 97.0
    rotor_inertia_kg_m2: float = 38_759_228.0
    generator_inertia_kg_m2: float = 534.116
    air_density_kg_m3: float = 1.225
    cut_in_m_s: float = 3.0
    rated_wind_m_s: float = 11.4
    cut_out_m_s: float = 25.0
    rated_rotor_speed_rpm: float = 12.1

    @property
    def rotor_diameter_m(self) -> float:
        return 2.0 * self.rotor_radius_m

    @property
    def rotor_area_m2(self) -> float:
        return np.pi * self.rotor_radius_m**2

    @property
    def drivetrain_inertia_kg_m2(self) -> float:
        """Inertia at the low-speed shaft: rotor plus generator reflected through the gearbox."""
        return self.rotor_inertia_kg_m2 + self.gearbox_ratio**2 * self.generator_inertia_kg_m2


class TableGrid(NamedTuple):
    """The uniform grid of an :class:`AeroTable`, as its scalar lookup (:func:`table_cell`) reads it."""

    tsr0: float
    inv_dtsr: float
    pitch0_rad: float
    inv_dpitch_rad: float
    n_tsr: float
    n_pitch: float


def _read_rosco_table(text: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Parse a ROSCO ``Cp_Ct_Cq`` text file into (pitch_deg, tsr, cp, ct)."""
    rows = [line.split() for line in text.splitlines()]
    numeric = [r for r in rows if r and not r[0].startswith("#")]
    pitch_deg = np.array(numeric[0], dtype=float)
    tsr = np.array(numeric[1], dtype=float)
    blocks = np.array(numeric[3:], dtype=float)
    n = tsr.size
    if blocks.shape != (3 * n, pitch_deg.size):
        raise ValueError(f"Cp/Ct table has shape {blocks.shape}, expected {(3 * n, pitch_deg.size)}")
    return pitch_deg, tsr, blocks[:n], blocks[n : 2 * n]


@dataclass(frozen=True)
class AeroTable:
    """Cp(lambda, pitch) and Ct(lambda, pitch) on a fine uniform grid, for fast bilinear lookup.

    The ROSCO table (TSR 2..14.5 step 0.5, pitch -5..30 deg step 1) is upsampled once with
    a bicubic spline, so the bilinear lookup is smooth to within the fine-grid spacing.
    Queries outside the table are clipped to its edges.
    """

    tsr0: float
    dtsr: float
    pitch0_rad: float
    dpitch_rad: float
    n_tsr: int
    n_pitch: int
    coeffs: np.ndarray = field(repr=False)  # (cells, 8): bilinear coefficients of Cp and Ct
    cp_coeffs: np.ndarray = field(repr=False)  # (cells, 4): those of Cp alone, for lookup_cp
    cp_max: float = 0.0
    tsr_opt: float = 0.0
    pitch_opt_rad: float = 0.0

    def lookup(self, tsr: np.ndarray, pitch_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Power and thrust coefficients at the given tip-speed ratios and pitch angles."""
        # np.minimum/np.maximum rather than np.clip: the latter's Python wrapper costs more
        # than the arithmetic on small arrays.
        u = np.minimum(np.maximum((tsr - self.tsr0) * (1.0 / self.dtsr), 0.0), self.n_tsr - 1.000001)
        w = np.minimum(np.maximum((pitch_rad - self.pitch0_rad) * (1.0 / self.dpitch_rad), 0.0), self.n_pitch - 1.000001)
        fu, i = np.modf(u)
        fw, j = np.modf(w)
        # One 64-byte row per query: ``take`` is several times faster than fancy indexing.
        g = self.coeffs.take((i * (self.n_pitch - 1) + j).astype(np.intp), axis=0)
        cp = g[..., 0] + fu * (g[..., 1] + fw * g[..., 3]) + fw * g[..., 2]
        ct = g[..., 4] + fu * (g[..., 5] + fw * g[..., 7]) + fw * g[..., 6]
        return cp, ct

    @property
    def grid(self) -> TableGrid:
        """The grid as :func:`table_cell` reads it (floats)."""
        return TableGrid(float(self.tsr0), 1.0 / self.dtsr, float(self.pitch0_rad), 1.0 / self.dpitch_rad,
                         float(self.n_tsr), float(self.n_pitch))

    def lookup_cp(self, tsr: np.ndarray, pitch_rad: np.ndarray) -> np.ndarray:
        """Power coefficient only (the estimator needs no thrust)."""
        u = np.minimum(np.maximum((tsr - self.tsr0) * (1.0 / self.dtsr), 0.0), self.n_tsr - 1.000001)
        w = np.minimum(np.maximum((pitch_rad - self.pitch0_rad) * (1.0 / self.dpitch_rad), 0.0), self.n_pitch - 1.000001)
        fu, i = np.modf(u)
        fw, j = np.modf(w)
        g = self.cp_coeffs.take((i * (self.n_pitch - 1) + j).astype(np.intp), axis=0)
        return g[..., 0] + fu * (g[..., 1] + fw * g[..., 3]) + fw * g[..., 2]


def _bilinear_coeffs(table: np.ndarray) -> np.ndarray:
    """Per-cell coefficients (a, b, c, d) of a + b fu + c fw + d fu fw."""
    c00 = table[:-1, :-1]
    c10 = table[1:, :-1]
    c01 = table[:-1, 1:]
    c11 = table[1:, 1:]
    return np.stack([c00, c10 - c00, c01 - c00, c11 - c10 - c01 + c00], axis=-1).reshape(-1, 4)


@lru_cache(maxsize=4)
def load_aero_table(upsample: int = 10) -> AeroTable:
    """Load the NREL 5 MW ROSCO Cp/Ct table shipped with the package."""
    from scipy.interpolate import RectBivariateSpline

    text = resources.files("apc_env").joinpath("data/nrel5mw/Cp_Ct_Cq.NREL5MW.txt").read_text()
    pitch_deg, tsr, cp, ct = _read_rosco_table(text)
    tsr_f = np.linspace(tsr[0], tsr[-1], (tsr.size - 1) * upsample + 1)
    pitch_f = np.linspace(pitch_deg[0], pitch_deg[-1], (pitch_deg.size - 1) * upsample + 1)
    cp_f = RectBivariateSpline(tsr, pitch_deg, cp, kx=3, ky=3, s=0)(tsr_f, pitch_f)
    ct_f = RectBivariateSpline(tsr, pitch_deg, ct, kx=3, ky=3, s=0)(tsr_f, pitch_f)
    ct_f = np.clip(ct_f, 0.0, None)
    coeffs = np.concatenate([_bilinear_coeffs(cp_f), _bilinear_coeffs(ct_f)], axis=1)
    k = np.unravel_index(np.argmax(cp_f), cp_f.shape)
    return AeroTable(
        tsr0=float(tsr_f[0]),
        dtsr=float(tsr_f[1] - tsr_f[0]),
        pitch0_rad=float(np.deg2rad(pitch_f[0])),
        dpitch_rad=float(np.deg2rad(pitch_f[1] - pitch_f[0])),
        n_tsr=tsr_f.size,
        n_pitch=pitch_f.size,
        coeffs=np.ascontiguousarray(coeffs),
        cp_coeffs=np.ascontiguousarray(coeffs[:, :4]),
        cp_max=float(cp_f[k]),
        tsr_opt=float(tsr_f[k[0]]),
        pitch_opt_rad=float(np.deg2rad(pitch_f[k[1]])),
    )


def aero_torque_thrust(
    turbine: TurbineParams,
    table: AeroTable,
    rotor_speed_rad_s: np.ndarray,
    wind_speed_m_s: np.ndarray,
    pitch_rad: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Aerodynamic torque (N m, low-speed shaft), thrust (N) and Ct of a rotor in uniform wind."""
    tsr = rotor_speed_rad_s * turbine.rotor_radius_m / wind_speed_m_s
    cp, ct = table.lookup(tsr, pitch_rad)
    q_coef = 0.5 * turbine.air_density_kg_m3 * turbine.rotor_area_m2
    torque, thrust = rotor_torque_thrust(q_coef, rotor_speed_rad_s, wind_speed_m_s, cp, ct)
    return torque, thrust, ct


@generic
def rotor_torque_thrust(q_coef: float, rotor_speed_rad_s, wind_speed_m_s, cp, ct):
    """Aerodynamic torque (N m) and thrust (N) of a rotor in uniform wind from its Cp and Ct:
    ``q v Cp / w`` and ``q Ct`` with ``q = q_coef v^2`` (``q_coef`` = rho A / 2), the speed
    floored at 1e-3 rad/s. The steady solver's law (:func:`aero_torque_thrust`, and the
    compiled twin in :func:`apc_env.core.steady_kernels.steady_points`)."""
    q = q_coef * (wind_speed_m_s * wind_speed_m_s)
    return q * wind_speed_m_s * cp / np.maximum(rotor_speed_rad_s, 1e-3), q * ct


@generic
def table_cell(grid: TableGrid, tsr: float, pitch_rad: float) -> tuple[float, float, float]:
    """Cell index (a whole float) and fractions of one (tsr, pitch) query: the scalar form of
    :meth:`AeroTable.lookup`.

    The same clipping and the same arithmetic, so that a kernel's lookup equals numpy's
    bitwise: for the clipped u >= 0, ``floor`` is ``modf``'s whole part, and the index is
    formed in floats and converted once, as numpy does. Float-only, so a loop of these
    compiles to SIMD.
    """
    u = min(max((tsr - grid.tsr0) * grid.inv_dtsr, 0.0), grid.n_tsr - 1.000001)
    w = min(max((pitch_rad - grid.pitch0_rad) * grid.inv_dpitch_rad, 0.0), grid.n_pitch - 1.000001)
    i = np.floor(u)
    j = np.floor(w)
    return i * (grid.n_pitch - 1.0) + j, u - i, w - j


@generic
def cp_ct_at(coeffs: np.ndarray, cell: float, fu: float, fw: float) -> tuple[float, float]:
    """Power and thrust coefficients of one table cell (:func:`table_cell`) at fractions (fu, fw)."""
    k = int(cell)
    cp = coeffs[k, 0] + fu * (coeffs[k, 1] + fw * coeffs[k, 3]) + fw * coeffs[k, 2]
    ct = coeffs[k, 4] + fu * (coeffs[k, 5] + fw * coeffs[k, 7]) + fw * coeffs[k, 6]
    return cp, ct


@generic
def cp_at(coeffs: np.ndarray, cell: float, fu: float, fw: float) -> float:
    """Power coefficient only (the estimator's lookup)."""
    k = int(cell)
    return coeffs[k, 0] + fu * (coeffs[k, 1] + fw * coeffs[k, 3]) + fw * coeffs[k, 2]
