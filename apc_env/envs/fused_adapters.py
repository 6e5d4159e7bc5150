"""The compiled adapters of one :class:`~.episodes.EpisodeBatch`: the constants they take, computed once
as the numpy path computes them, and the calls after each core step (:mod:`.fused`, :mod:`.fused_shares`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from apc_env.core import FarmState
from apc_env.core.records import as_record
from apc_env.core.state import CTL, FLAG
from apc_env.core.ufuncs import exp
from apc_env.scoring import reward_weights

from . import fused as fused_kernels
from . import fused_shares
from .allocation import SATURATED_DEMAND
from .observation import PRIVILEGED_STATE_FIELDS, TURBINE_INFO_FOR_OBS

if TYPE_CHECKING:
    from .episodes import EpisodeBatch

__all__ = ["CompiledAdapters"]

_RAD_TO_DEG = 180.0 / math.pi


class CompiledAdapters:
    """The reward, the set points, the observation and the ``shares`` split of a batch in compiled passes,
    bitwise equal to the batch's numpy methods (``tests/test_fused.py``)."""

    def __init__(self, batch: "EpisodeBatch") -> None:
        self.batch = b = batch
        self.reward_plan = as_record(fused_kernels.RewardPlan(
            power_row=CTL["power_w"], thrust_row=CTL["thrust_n"], pitch_row=CTL["pitch_rad"], deg_per_rad=_RAD_TO_DEG,
            weights=reward_weights(b.farm_rated_w, b.control_dt_s),
        ))
        exact = [(fused_kernels.SRC_FLAGS, FLAG[key]) if key in FLAG else (fused_kernels.SRC_CTL, CTL[key])
                 for key in TURBINE_INFO_FOR_OBS]
        self.scada_sources = np.array(exact, dtype=np.int64)  # what SCADA samples
        sources = [(fused_kernels.SRC_MEAS, k) for k in range(len(exact))] if b.scada.active else list(exact)
        if b.version >= 1:
            sources.append((fused_kernels.SRC_FLAGS, FLAG["in_service"]))
        if b.layout.privileged:
            sources += [(fused_kernels.SRC_CTL, CTL[k]) for k in PRIVILEGED_STATE_FIELDS]
        self.obs_plan = (np.array(sources, dtype=np.int64), np.ascontiguousarray(b.layout.inv_scale, dtype=np.float64),
                         b.lags, len(b.layout.farm_features))  # a fused.ObservationPlan, plain
        self.per_step = 1.0 / b.n_steps  # each farm's 1 / n_steps, as the numpy path divides
        self.no_meas = np.zeros((1, 1, 1, 1))  # no SCADA ring: the observation reads the state
        self.no_slots = np.zeros(b.num, dtype=np.int64)
        self.half_rated_w = 0.5 * b.rated_power_w  # as action_to_demand computes it
        shown = {k: sources[TURBINE_INFO_FOR_OBS.index(k)] for k in fused_shares.SHARES_SOURCES[:3]}
        shown["in_service"] = (fused_kernels.SRC_FLAGS, FLAG["in_service"])
        self.shares_sources = np.array([shown[k] for k in fused_shares.SHARES_SOURCES], dtype=np.int64)
        self.shares_consts = as_record(fused_shares.SharesConstants(  # as the numpy path computes them
            gain=b._ccl_gain, dt_s=b.control_dt_s, rated_w=b.rated_power_w,
            blocked_w=b.rated_power_w * SATURATED_DEMAND))

    def clock(self) -> tuple:
        """The fields of a :class:`.fused.Clock` (a plain tuple: the kernels take it so)."""
        b = self.batch
        return b.steps, b.signal_start_step, b.n_steps, self.per_step

    def shown(self) -> tuple:
        """The fields of a :class:`.fused.Shown`: the SCADA's ring, or the state's blocks alone."""
        b = self.batch
        meas, slots = b.scada.ring_slots() if b.scada.active else (self.no_meas, self.no_slots)
        return b.state.ctl, b.state.flags, meas, slots

    def shares_demand(self, logits: np.ndarray) -> np.ndarray:
        """:meth:`.EpisodeBatch.shares_demand` of clipped logits (B, N) (:func:`.fused_shares.clip_logits`, overwritten) in one
        compiled pass (:func:`.fused_shares.shares_demand`), bitwise: the exponentials are the numpy path's (:func:`apc_env.core.ufuncs.exp`)."""
        b = self.batch
        b._check_running()
        ccl = b.action_mode == "shares_ccl"
        u_next = np.empty(b.num) if ccl else b.ccl_u_w
        demand = np.empty(b._action_shape)
        fused_shares.shares_demand(
            exp(logits, out=logits), self.shown(), self.shares_sources, self.clock(), b.farm_reference_now_w,
            b.farm_power_w, b.reference.arrays(), self.shares_consts, ccl, b.ccl_u_w, u_next, demand,
        )
        b.ccl_u_w = u_next  # a new array (shares_ccl): a saved state's is never written into
        return demand

    def after_step(self, state: FarmState) -> np.ndarray:
        """:meth:`.EpisodeBatch.step`'s bookkeeping after the core in the compiled kernels (v1), into new
        arrays as the numpy path makes them; returns the observation, computed too."""
        b = self.batch
        num = b.num
        # two new blocks, their rows the step's arrays: no one writes into them later
        farm = np.empty((3 + fused_kernels.N_REWARD_TERMS, num))
        power, ref, reward, terms = farm[0], farm[1], farm[2], farm[3:]
        prev_thrust, prev_pitch = np.empty((2, *b._action_shape))
        out = (b._prev_thrust_n, b._prev_pitch_rad, prev_thrust, prev_pitch, power, ref, reward, terms)
        clock, reference, plan = self.clock(), b.reference.arrays(), self.reward_plan
        obs = None
        if not b.scada.active:  # both kernels in one call
            obs = np.empty((num, b.layout.size), np.float32)
            b.model.run_kernel("after_step_observe", num, fused_kernels.after_step_observe,
                               fused_kernels.after_step_observe_parallel,
                               self.shown(), clock, reference, plan, out, self.obs_plan, obs)
        else:
            b.model.run_kernel("after_step", num, fused_kernels.after_step, fused_kernels.after_step_parallel,
                               state.ctl, clock, reference, plan, out)
        b._prev_thrust_n, b._prev_pitch_rad = prev_thrust, prev_pitch
        b.farm_power_w, b.farm_reference_now_w, b.reward = power, ref, reward
        b.reward_terms = dict(zip(b.reward_keys, terms))
        if b.scada.active:  # else the observation reads the state itself
            b.scada.push_compiled(state.ctl, state.flags, self.scada_sources)
        return self.observation() if obs is None else obs

    def observation(self) -> np.ndarray:
        """:meth:`.EpisodeBatch.observation` in one compiled pass (:func:`.fused.observation`)."""
        b = self.batch
        out = np.empty((b.num, b.layout.size), np.float32)
        args = (self.shown(), self.clock(), b.reference.arrays(), self.obs_plan, b.farm_power_w, out)
        b.model.run_kernel("observation", b.num, fused_kernels.observation, fused_kernels.observation_parallel, *args)
        return out
