"""Ambient inflow: mean speed and direction, with optional seeded longitudinal fluctuations.

Fluctuations follow the Kaimal spectrum of IEC 61400-1 (ed. 3, annex C) for the longitudinal
component, ``S(f) = 4 sigma^2 (L/U) / (1 + 6 f L/U)^(5/3)`` with L = 8.1 Lambda = 340.2 m at
hub heights above 60 m. One series is drawn per *lateral lane* (turbines whose crosswind
positions lie within half a rotor diameter share a lane) and advected downstream with
Taylor's frozen-turbulence hypothesis, so a downstream turbine sees what its upstream
neighbour saw ``dx / U`` seconds earlier. Lanes are independent: no lateral coherence model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .ufuncs import power


@dataclass(frozen=True)
class InflowParams:
    """Fluctuation synthesis settings."""

    kaimal_length_m: float = 340.2
    sample_dt_s: float = 1.0  # Kaimal energy above the 0.5 Hz Nyquist frequency is small


def wind_frame(turbine_xy_m: np.ndarray, wind_direction_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Streamwise and crosswind coordinates (m) of turbines for a meteorological wind direction.

    ``turbine_xy_m`` is (B, N, 2) with x east and y north; a direction of 270 deg blows from
    the west, towards +x. Returns (B, N) streamwise and crosswind coordinates.
    """
    phi = np.deg2rad(wind_direction_deg)[:, None]
    ux, uy = -np.sin(phi), -np.cos(phi)
    x, y = turbine_xy_m[..., 0], turbine_xy_m[..., 1]
    return x * ux + y * uy, -x * uy + y * ux


def lanes(crosswind_m: np.ndarray, diameter_m: float) -> np.ndarray:
    """Integer lane index per turbine: crosswind position rounded to half a diameter."""
    return np.round(crosswind_m / (0.5 * diameter_m)).astype(np.int64)


def kaimal_series(
    rng: np.random.Generator,
    n_series: int,
    duration_s: float,
    mean_speed_m_s: float,
    intensity: float,
    p: InflowParams,
    length_m: float | None = None,
) -> np.ndarray:
    """Zero-mean Kaimal fluctuations (m/s), shape (n_series, n_samples), std = intensity * U.

    Complex Gaussian Fourier coefficients shaped by the Kaimal spectrum, one inverse FFT per
    series; the std is normalised exactly. ``length_m`` overrides the Kaimal length scale.
    """
    return kaimal_batch([rng], n_series, duration_s, np.array([mean_speed_m_s]), np.array([intensity]), p, length_m)[0]


def kaimal_batch(
    rngs: list[np.random.Generator],
    n_series: int,
    duration_s: float,
    mean_speed_m_s: np.ndarray,
    intensity: np.ndarray,
    p: InflowParams,
    length_m: float | None = None,
    chunk: int = 128,
) -> np.ndarray:
    """:func:`kaimal_series` for B farms at once, (B, n_series, n_samples), float32.

    Farm b draws its phases from ``rngs[b]`` only, exactly as it would alone, so a batch
    equals B single draws; the inverse FFTs run in chunks of farms.
    """
    n = int(np.ceil(duration_s / p.sample_dt_s)) + 2
    n_fft = 1 << int(np.ceil(np.log2(max(n, 16))))
    f = np.fft.rfftfreq(n_fft, p.sample_dt_s)[1:]
    length = p.kaimal_length_m if length_m is None else length_m
    speeds = np.asarray(mean_speed_m_s, dtype=float)
    out = np.empty((len(rngs), n_series, n), dtype=np.float32)
    for lo in range(0, len(rngs), chunk):
        hi = min(lo + chunk, len(rngs))
        lu = (length / speeds[lo:hi])[:, None, None]
        amp = np.sqrt(4.0 * lu / power(1.0 + 6.0 * f * lu, 5.0 / 3.0))
        # complex Gaussian coefficients: a Gaussian process with the Kaimal spectrum
        z = np.stack([rngs[b].standard_normal(size=(n_series, f.size, 2)) for b in range(lo, hi)])
        spec = np.zeros((hi - lo, n_series, f.size + 1), dtype=complex)
        spec.real[..., 1:] = amp * z[..., 0]
        spec.imag[..., 1:] = amp * z[..., 1]
        u = np.fft.irfft(spec, n=n_fft, axis=-1)[..., :n]
        u -= u.mean(axis=-1, keepdims=True)
        std = u.std(axis=-1, keepdims=True)
        scale = (np.asarray(intensity, dtype=float)[lo:hi] * speeds[lo:hi])[:, None, None]
        out[lo:hi] = u * (scale / np.where(std > 0, std, 1.0))
    return out


def direction_at_deg(times_s: np.ndarray, directions_deg: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Piecewise-linear wind direction at times ``t_s`` (...,) from breakpoints (..., K).

    Constant before the first and after the last breakpoint; two breakpoints at the same
    time make a step there (and repeating the last one, as a batch's padding does, adds
    nothing). The kernels use the same formula.
    """
    d = directions_deg[..., 0].copy()
    for k in range(times_s.shape[-1] - 1):
        span = times_s[..., k + 1] - times_s[..., k]
        since = t_s - times_s[..., k]
        ramp = np.minimum(np.maximum(since, 0.0), span) / np.maximum(span, 1e-12)
        w = np.where(span > 0.0, ramp, np.where(since >= 0.0, 1.0, 0.0))
        d = d + w * (directions_deg[..., k + 1] - directions_deg[..., k])
    return d


def flow_axes(direction_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vector (east, north) the wind blows towards, for a meteorological direction."""
    phi = np.deg2rad(direction_deg)
    return -np.sin(phi), -np.cos(phi)
