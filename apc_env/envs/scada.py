"""The turbine measurements the farm controller receives (SCADA): delayed and noisy."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import fused as fused_kernels
from .observation import TURBINE_INFO_FOR_OBS
from .state import copy_generator

__all__ = ["NOISY_MEASUREMENTS", "Scada"]

NOISY_MEASUREMENTS: tuple[str, ...] = ("power_w", "thrust_n", "wind_speed_est_m_s", "available_power_w")
"""The SCADA measurements that ``scada_noise`` perturbs: the transducer power, the thrust and wind estimates and
what is derived from them. Rotor speed and pitch come from encoders (exact here), the demand is the controller's
own command and the saturation flag a status bit."""


class Scada:
    """The turbine measurements the farm controller receives: delayed by ``scada_delay_s`` and noisy.

    A ring of the last D + 1 samples (D = the batch's longest delay in control steps; farm b
    reads the sample of its own delay D_b); each sample of a noisy farm gets its own Gaussian
    noise (relative std ``scada_noise``, per farm) from farm b's noise generator, which is
    seeded from the episode's seed, so that farm b of a batch sees what it sees alone. A farm
    with no delay and no noise sees the exact measurements; a batch where no farm has either
    passes them through untouched.
    """

    NOISE_BLOCK = 32
    """Samples of noise drawn per call of a farm's generator."""

    def __init__(self, measurements: Any, num: int, n_features: int, n_turbines: int, dt_s: float) -> None:
        farms = list(measurements) if isinstance(measurements, (list, tuple)) else [measurements] * num
        self.delays = np.array([int(round(m.scada_delay_s / dt_s)) for m in farms], dtype=np.int64)
        self.noises = np.array([float(m.scada_noise) for m in farms])
        self.delay = int(self.delays.max())
        self.noise = float(self.noises.max())
        self.active = self.delay > 0 or self.noise > 0
        self.num = num
        self._one_delay = bool(np.all(self.delays == self.delay))
        self._noisy = self.noises > 0
        self._noisy_rows = np.flatnonzero([k in NOISY_MEASUREMENTS for k in TURBINE_INFO_FOR_OBS])
        self._ring = np.zeros((self.delay + 1, n_features, num, n_turbines)) if self.active else None
        self._head = 0
        self._rngs: list[np.random.Generator | None] = [None] * num
        self._latest: list[np.ndarray] = []
        # each farm's noise is drawn NOISE_BLOCK samples at a time (the same numbers, in the same
        # order, as a draw per sample: one generator call per farm per block instead of per step)
        self._eps = np.empty((num, self.NOISE_BLOCK, self._noisy_rows.size, n_turbines)) if self.noise > 0 else None
        self._used = np.where(self._noisy, self.NOISE_BLOCK, 0)  # an exact farm never draws
        # the compiled sample's view of the same: each feature's row of the noise buffer (-1: exact)
        self._noise_row = np.full(n_features, -1, dtype=np.int64)
        if self.noise > 0:
            self._noise_row[self._noisy_rows] = np.arange(self._noisy_rows.size)

    @classmethod
    def nbytes_per_farm(cls, measurement: Any, n_turbines: int, dt_s: float) -> int:
        """Bytes of one farm's ring and noise buffer, for memory checks: those of a batch of one."""
        one = cls(measurement, 1, len(TURBINE_INFO_FOR_OBS), n_turbines, dt_s)
        return sum(a.nbytes for a in (one._ring, one._eps) if a is not None)

    def state_dict(self) -> dict[str, Any]:
        eps = None if self._eps is None else self._eps.copy()
        return {"ring": self._ring, "head": self._head, "rngs": list(self._rngs), "noise": eps, "used": self._used.copy()}

    def take(self, idx: np.ndarray) -> dict[str, Any]:
        """:meth:`state_dict` of the farms ``idx`` (new arrays and generators: the noise to come is the same)."""
        ring = None if self._ring is None else np.ascontiguousarray(self._ring[:, :, idx])
        eps = None if self._eps is None else self._eps[idx]
        rngs = [copy_generator(self._rngs[i]) for i in idx]
        return {"ring": ring, "head": self._head, "rngs": rngs, "noise": eps, "used": self._used[idx]}

    def load_state_dict(self, saved: dict[str, Any], exact: list[np.ndarray]) -> None:
        self._ring, self._head, self._rngs = saved["ring"], int(saved["head"]), list(saved["rngs"])
        if saved.get("noise") is not None:
            self._eps, self._used = saved["noise"].copy(), saved["used"].copy()
        else:  # saved by a version that drew per sample: its generators are where its samples end
            self._used = np.where(self._noisy, self.NOISE_BLOCK, 0)
        self._latest = exact

    def reset(self, farms: np.ndarray, seeds: list[int], exact: list[np.ndarray]) -> None:
        """New episodes of ``farms``: their ring filled with the (noisy) measurement at the reset."""
        self._latest = exact
        if not self.active:
            return
        for b, seed in zip(farms, seeds):
            self._rngs[b] = np.random.default_rng([seed, 1])  # a stream of its own: the core's draws are unchanged
        self._used[farms] = np.where(self._noisy[farms], self.NOISE_BLOCK, 0)  # a new generator: draw afresh
        sample = self._noisy_sample(exact, farms)
        self._ring[:, :, farms] = sample[None]

    def push(self, exact: list[np.ndarray]) -> None:
        """A new sample after a step."""
        self._latest = exact
        if not self.active:
            return
        self._head = (self._head + 1) % self._ring.shape[0]
        self._ring[self._head] = self._noisy_sample(exact, np.arange(self.num))

    def push_compiled(self, ctl: np.ndarray, flags: np.ndarray, sources: np.ndarray) -> None:
        """:meth:`push` of an active SCADA in one compiled pass (:func:`.fused.scada_sample`), from the
        state's blocks (``sources``: each measurement's block and row), to the bit of the numpy path."""
        self._head = (self._head + 1) % self._ring.shape[0]
        eps = _NO_NOISE
        if self.noise > 0:
            eps = self._eps
            if _max(self._used) >= self.NOISE_BLOCK:
                self._refill(np.flatnonzero(self._used >= self.NOISE_BLOCK))
        fused_kernels.scada_sample(ctl, flags, sources, self._noise_row, self.noises, eps, self._used,
                                   self._ring[self._head])

    def measurements(self) -> list[np.ndarray]:
        """The per-turbine measurements the observation shows now."""
        if not self.active:
            return list(self._latest)
        return list(self.shown())

    def ring_slots(self) -> tuple[np.ndarray, np.ndarray]:
        """The ring (D + 1, F, B, N) and each farm's slot in it (B,): what :meth:`shown` gathers,
        for the compiled observation to read in place."""
        return self._ring, np.mod(self._head - self.delays, self._ring.shape[0])

    def shown(self) -> np.ndarray:
        """(F, B, N): the ring's sample each farm's observation shows now, that of its own delay
        (active SCADA only; a view when every farm has the same delay, else a new array)."""
        size = self._ring.shape[0]
        if self._one_delay:
            return self._ring[(self._head - self.delay) % size]
        slot = (self._head - self.delays) % size
        return np.ascontiguousarray(self._ring[slot, :, np.arange(self.num)].transpose(1, 0, 2))

    def _noisy_sample(self, exact: list[np.ndarray], farms: np.ndarray) -> np.ndarray:
        """(F, b, N) measurements of ``farms``, each noisy one of a noisy farm times (1 + noise eps), eps
        drawn farm by farm from the farm's own generator (so a farm sees the same noise in any batch)."""
        every = farms.size == self.num
        x = np.stack([np.asarray(e, dtype=float) if every else np.asarray(e, dtype=float)[farms] for e in exact])
        if self.noise > 0:
            noisy = self._noisy[farms]
            if not noisy.all():
                farms, x_all, x = farms[noisy], x, x[:, noisy]
            self._refill(farms)
            used = self._used[farms]
            self._used[farms] = used + 1
            eps = self._eps[farms, used]  # (F, rows, N): each farm's next sample
            x[self._noisy_rows] *= 1.0 + self.noises[farms][None, :, None] * eps.transpose(1, 0, 2)
            if not noisy.all():
                x_all[:, noisy] = x
                x = x_all
        return x

    def _refill(self, farms: np.ndarray) -> None:
        """Each of ``farms`` (ascending) whose noise block is used up draws its next NOISE_BLOCK
        samples' noise in one call of its own generator, and starts the block anew."""
        for b in farms[self._used[farms] >= self.NOISE_BLOCK]:
            self._rngs[b].standard_normal(out=self._eps[b])
            self._used[b] = 0


_NO_NOISE = np.zeros((1, 1, 1, 1))


_max = np.maximum.reduce
