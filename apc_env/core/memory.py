"""How much memory a batch's state takes, estimated from its array shapes before allocating.

Per farm of N turbines for an episode of T seconds (1 s turbulence samples, float32):

    bytes = N (340 + 48 P + 16 L + 4 S_w + 16 F) + 4 F n_lanes S_f + 57 (+16 K with a direction profile)

with L = ceil(d_max / U_min - 1) + 3 the wake history (d_max the farm's largest turbine
distance, U_min the slowest mean wind), S_w = ceil(T + 10) + 2 wake-turbulence samples (0 if
that is switched off), F = 1 with ambient fluctuations (S_f = S_w + the advection lead) and
0 without, and P the compiled wake tick's pair slots per rotor (the most upstream rotors any rotor
of the batch has in its wake cut-off, at most N - 1, the bound taken before a reset). 316 N are
the control and wake blocks (two control blocks: the current one and a spare), positions and
trip times. The paper's 3 x 3 farm at 12.75 m/s and 1000 s: about 55 kB (P = 2); linear in T,
and in d_max / U_min through L.
"""

from __future__ import annotations

import math

import numpy as np

from .state import CTL_FIELDS, FLAG_FIELDS, WAKE_FIELDS

MEMORY_FRACTION = 0.5
"""A batch may take at most this fraction of the memory the kernel reports available."""


def history_len_for(max_distance_m: float, min_wind_m_s: float, advection_factor: float = 1.0,
                    wake_dt_s: float = 1.0) -> int:
    """Wake history length for pairs up to ``max_distance_m`` apart at the slowest wind."""
    lag = max(max_distance_m / (advection_factor * min_wind_m_s) / wake_dt_s - 1.0, 0.0)
    return int(math.ceil(lag)) + 3


def estimate_state_nbytes(
    n_farms: int,
    n_turbines: int,
    episode_s: float,
    history_len: int,
    *,
    wake_turbulence: bool = True,
    fluctuation_lanes: int = 0,
    fluctuation_lead_s: float = 0.0,
    direction_breaks: int = 0,
    sample_dt_s: float = 1.0,
    wake_pair_slots: int | None = None,
) -> int:
    """Bytes of the core state of ``n_farms`` farms, from the shapes :meth:`FarmModel.reset` allocates.

    ``fluctuation_lanes`` 0: no ambient fluctuations. ``direction_breaks``: breakpoints of a
    direction profile (0: none). ``wake_pair_slots``: the compiled wake tick's pair slots per rotor
    (None: N - 1, the most there can be). Excludes the numpy path's pair lists (the compiled backend
    frees them after reset) and transient arrays during reset.
    """
    n = n_turbines
    slots = max(1, n - 1 if wake_pair_slots is None else wake_pair_slots)
    per_turbine = (2 * len(CTL_FIELDS) * 8 + 2 * len(FLAG_FIELDS) + len(WAKE_FIELDS) * 8
                   + 3 * 8  # stream, cross, trip times
                   + 16  # positions
                   + 2 * history_len * 8
                   + 8 + slots * 6 * 8)  # the wake tick's pair tables: a count, (j, lag) and (dx, dy, frac, factor)
    samples = math.ceil((episode_s + 10.0) / sample_dt_s) + 2
    if wake_turbulence:
        per_turbine += samples * 4
    per_farm = n * per_turbine + 3 * 8 + 4 * 8 + 1  # clocks and ring heads; wind, direction, TI, fluctuation; turning
    if fluctuation_lanes:
        fl_samples = math.ceil((episode_s + 10.0 + fluctuation_lead_s) / sample_dt_s) + 2
        per_farm += fluctuation_lanes * fl_samples * 4 + n * 16
    if direction_breaks:
        per_farm += direction_breaks * 16
    return int(n_farms * per_farm)


def layout_nbytes(n_farms: int, turbine_xy_m: np.ndarray, episode_s: float, min_wind_m_s: float, *,
                  fluctuations: bool = False, wake_turbulence: bool = True, direction_breaks: int = 0,
                  diameter_m: float = 126.0) -> int:
    """:func:`estimate_state_nbytes` for ``n_farms`` farms of one (N, 2) layout, an upper bound
    over wind directions: the history covers the layout's largest distance at ``min_wind_m_s``."""
    xy = np.asarray(turbine_xy_m, dtype=float)
    d_max = float(np.max(np.linalg.norm(xy[:, None] - xy[None], axis=-1), initial=0.0))
    lead = 128.0 * math.ceil(d_max / min_wind_m_s / 128.0)
    lanes = int(math.ceil(2.0 * d_max / diameter_m)) + 1 if fluctuations else 0
    return estimate_state_nbytes(n_farms, xy.shape[0], episode_s, history_len_for(d_max, min_wind_m_s),
                                 wake_turbulence=wake_turbulence, fluctuation_lanes=min(lanes, xy.shape[0]),
                                 fluctuation_lead_s=lead, direction_breaks=direction_breaks)


def available_memory_bytes() -> int | None:
    """``MemAvailable`` from /proc/meminfo, or None where there is none."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def check_memory(nbytes: int, what: str) -> None:
    """MemoryError (one line, with the figures) if ``nbytes`` exceed the allowed share of memory."""
    available = available_memory_bytes()
    if available is None:
        return
    limit = MEMORY_FRACTION * available
    if nbytes > limit:
        raise MemoryError(
            f"{what} needs about {nbytes / 1e9:.2f} GB, more than {MEMORY_FRACTION:.0%} of the "
            f"{available / 1e9:.2f} GB available (MemAvailable): use fewer farms or shorter episodes"
        )
