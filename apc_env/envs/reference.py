"""The farm set points every farm receives: a compact table per farm, read at any control step."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from apc_env.scenario import Scenario

__all__ = ["REFERENCE_DT_S", "ReferenceTable"]

REFERENCE_DT_S = 1.0
"""Resolution of the stored reference: the shipped signals are linear between whole seconds after their start
(the AGC record's 2 s samples, the synthetic signals' 1 s ones), so a 1 s table with linear interpolation is
exact for them and costs 8 bytes a second per farm instead of 80."""


class ReferenceTable:
    """The farm set point every farm receives, stored compactly and read at any control step.

    Before the signal starts the set point is the initial derate. From the start it is the
    scenario's reference sampled every ``REFERENCE_DT_S`` and interpolated linearly, or, when
    set points arrive every T s (``measurement.setpoint_period_s``), sampled every T s and held.
    Each farm has its own table (length, resolution, hold or not) from its own base scenario.
    """

    def __init__(self, bases: Sequence[Scenario], farm_rated_w: float, dt_s: float) -> None:
        num = len(bases)
        periods = np.array([b.measurement.setpoint_period_s for b in bases], dtype=float)
        self.hold = periods > 0.0
        """(B,) True where the farm holds each set point (received every T s), else interpolates."""
        self.table_dt_s = np.where(self.hold, periods, REFERENCE_DT_S)
        spans = np.array([max(b.episode_s - b.reference.signal_start_s, 0.0) for b in bases])
        self.sizes = np.array([int(math.ceil(span / dt + 1e-9)) + 2 for span, dt in zip(spans, self.table_dt_s)],
                              dtype=np.int64)
        self.size = int(self.sizes.max())
        self.table_w = np.zeros((num, self.size))
        self.start_s = np.zeros(num)
        self.initial_w = np.zeros(num)
        self.farm_rated_w = farm_rated_w
        self.dt_s = dt_s
        self._row = np.arange(num, dtype=np.int64)
        self._inv_table_dt = 1.0 / self.table_dt_s
        self.params = np.ascontiguousarray(np.stack(
            [np.full(num, dt_s), self._inv_table_dt, self.sizes.astype(float), self.hold.astype(float)], axis=1))
        """(B, 4): each farm's (dt, 1 / table dt, size, hold) for the compiled lookup (:func:`.fused.set_point_w`)."""
        self._any_hold, self._all_hold = bool(self.hold.any()), bool(self.hold.all())

    ARRAYS: tuple[str, ...] = ("table_w", "start_s", "initial_w")

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The fields of a :class:`.fused.Reference` (a plain tuple: the kernels take it so)."""
        return self.table_w, self.start_s, self.initial_w, self.params

    def state_dict(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in self.ARRAYS}

    def take(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`state_dict` of the farms ``idx`` (new arrays)."""
        return {k: getattr(self, k)[idx] for k in self.ARRAYS}

    def load_state_dict(self, saved: dict[str, np.ndarray]) -> None:
        for k in self.ARRAYS:
            if np.shape(saved[k]) != getattr(self, k).shape:
                raise ValueError(f"set-point state: {k} has shape {np.shape(saved[k])}, expected {getattr(self, k).shape}")
            setattr(self, k, np.array(saved[k], dtype=float))

    def fill(self, b: int, sc: Scenario) -> None:
        """Farm b's set points for the drawn scenario ``sc`` (a shorter table than the batch's is
        padded with its last value, which the lookups never reach)."""
        n = sc.n_turbines
        size = int(self.sizes[b])
        self.start_s[b] = sc.reference.signal_start_s
        self.initial_w[b] = sc.farm_reference_w(np.array(0.0), n, self.farm_rated_w / n)  # used before the start only
        times = self.start_s[b] + np.arange(size) * self.table_dt_s[b]
        self.table_w[b, :size] = sc.farm_reference_w(times, n, self.farm_rated_w / n)
        self.table_w[b, size:] = self.table_w[b, size - 1]

    def at(self, steps: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Set points at ``steps`` (shape (B,) or (B, K)) of the farms ``rows`` (default all)."""
        rows = self._row if rows is None else np.asarray(rows)
        lead = (slice(None),) + (None,) * (steps.ndim - 1)
        rel = steps * self.dt_s - self.start_s[rows][lead]
        pos = np.maximum(rel, 0.0) * self._inv_table_dt[rows][lead]
        flat = self.table_w.reshape(-1)
        base = (rows * self.size)[lead]
        size = self.sizes[rows][lead]
        value = None
        if self._any_hold:
            i = np.minimum(np.floor(pos + 1e-9).astype(np.int64), size - 1)
            value = flat.take(base + i)
        if not self._all_hold:
            i = np.minimum(pos.astype(np.int64), size - 2)
            f = pos - i
            lo = flat.take(base + i)
            interpolated = lo + f * (flat.take(base + i + 1) - lo)
            value = interpolated if value is None else np.where(self.hold[rows][lead], value, interpolated)
        return np.where(rel < -1e-9, self.initial_w[rows][lead], value)
