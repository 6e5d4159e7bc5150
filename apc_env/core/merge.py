"""Merging a batch state with freshly reset farms (``FarmModel.reset_subset``), and taking some of its
farms as a batch of their own (:func:`take_farms`, the env's snapshots of chosen sub-envs)."""

from __future__ import annotations

from copy import copy

import numpy as np

from .state import FarmState


def unrolled(ring: np.ndarray, head: np.ndarray, length: int) -> np.ndarray:
    """Ring buffers (2, L, B, N) reordered oldest to newest and padded at the old end to ``length``."""
    l0 = ring.shape[1]
    order = (head[None, :] + 1 + np.arange(l0)[:, None]) % l0  # (L, B)
    lin = np.take_along_axis(ring, order[None, :, :, None], axis=1)
    if length > l0:
        lin = np.concatenate([np.repeat(lin[:, :1], length - l0, axis=1), lin], axis=1)
    return lin


def merge_states(old: FarmState, new: FarmState, idx: np.ndarray, conditions, length: int) -> FarmState:
    """``old`` with the farms ``idx`` replaced by ``new``'s; wake rings unrolled to ``length``."""
    out = copy(old)
    out.spare = out.spare_flags = None
    for name in ("ctl", "flags", "wake"):
        arr = np.array(getattr(old, name), copy=True)
        arr[:, idx] = getattr(new, name)
        setattr(out, name, arr)
    for name in ("time_s", "steps", "trip_time_s"):
        arr = np.array(getattr(old, name), copy=True)
        arr[idx] = getattr(new, name)
        setattr(out, name, arr)
    if old.hist.shape[1] == length and new.hist.shape[1] == length and np.array_equal(new.head, np.zeros_like(new.head)):
        hist = np.array(old.hist, copy=True)
        hist[:, :, idx] = new.hist
        head = np.array(old.head, copy=True)
        head[idx] = new.head
    else:
        hist = unrolled(old.hist, old.head, length)
        hist[:, :, idx] = unrolled(new.hist, new.head, length)
        head = np.full_like(old.head, length - 1)
    out.hist, out.head = np.ascontiguousarray(hist), head
    out.conditions = conditions
    out.fluct, out.fluct_lane, out.fluct_offset_s = _merge_fluct(old, new, idx)
    out.wake_xi = _merge_series(old.wake_xi, new.wake_xi, idx, old.batch_shape)
    return out


def _merge_series(old: np.ndarray | None, new: np.ndarray | None, idx: np.ndarray, shape) -> np.ndarray | None:
    """Time-major per-rotor series (S, B, N) of kept farms with those of freshly reset ones."""
    if old is None and new is None:
        return None
    old = np.zeros((2,) + shape, dtype=np.float32) if old is None else old
    new = np.zeros((2, idx.size, shape[1]), dtype=np.float32) if new is None else new
    s = max(old.shape[0], new.shape[0])
    out = np.pad(old, ((0, s - old.shape[0]), (0, 0), (0, 0)), mode="edge")
    out[:, idx] = np.pad(new, ((0, s - new.shape[0]), (0, 0), (0, 0)), mode="edge")
    return out


def _merge_fluct(old: FarmState, new: FarmState, idx: np.ndarray):
    """Combine the inflow fluctuation series of kept and freshly reset farms."""
    if old.fluct is None and new.fluct is None:
        return None, None, None
    bsz, nt = old.batch_shape
    parts = []
    for st, n in ((old, bsz), (new, idx.size)):
        if st.fluct is None:
            parts.append((np.zeros((n, 1, 2), dtype=np.float32), np.zeros((n, nt), dtype=np.int64), np.zeros((n, nt))))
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


def take_farms(state: FarmState, idx: np.ndarray) -> FarmState:
    """A new batch state of the farms ``idx`` of ``state`` (in that order, repeats allowed): new arrays,
    nothing shared with ``state``, so both continue independently.

    Farm j of the result continues exactly as farm ``idx[j]`` would: a farm's future does not
    depend on its neighbours in the batch. The wake clock's phase is kept; a numpy path's wake
    geometry is rebuilt on the next tick.
    """
    idx = np.asarray(idx, dtype=np.int64)
    if idx.ndim != 1 or idx.size == 0 or idx.min() < 0 or idx.max() >= state.head.shape[0]:
        raise ValueError(f"farms: expected a non-empty list of farm indices below {state.head.shape[0]}, got {idx}")
    out = copy(state)
    out.spare = out.spare_flags = None
    out.geometry = None
    for name in ("ctl", "flags", "wake"):
        setattr(out, name, np.ascontiguousarray(getattr(state, name)[:, idx]))
    for name in ("time_s", "steps", "head", "stream_m", "cross_m", "trip_time_s"):
        setattr(out, name, getattr(state, name)[idx])
    out.hist = np.ascontiguousarray(state.hist[:, :, idx])
    out.conditions = state.conditions.select(idx)
    if state.fluct is not None:
        lanes_ = state.fluct.shape[1]
        local = state.fluct_lane[idx] - (idx * lanes_)[:, None]
        out.fluct = np.ascontiguousarray(state.fluct[idx])
        out.fluct_lane = np.arange(idx.size)[:, None] * lanes_ + local
        out.fluct_offset_s = state.fluct_offset_s[idx]
    if state.wake_xi is not None:
        out.wake_xi = np.ascontiguousarray(state.wake_xi[:, idx])
    return out
