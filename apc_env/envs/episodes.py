"""The bookkeeping all three adapters share: B episodes on one batched farm state.

:class:`EpisodeBatch` draws each episode's concrete scenario, builds the core's inputs,
precomputes the farm reference, maps actions to demands, and computes the observation,
reward and ``info`` arrays, all batched on axis 0. The single-agent env is a batch of one,
the vector env a batch of ``num_envs`` and the PettingZoo env reuses the single env; so each
piece of logic exists once. No physics here: that is :class:`apc_env.core.FarmModel`'s.

Clock: after ``k`` control steps the time is ``k * control_dt_s`` and the reward compares
farm power with the reference at that time; an episode has ``scenario.n_steps`` steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from apc_env.core import FarmConditions, FarmModel, FarmState, SimParams
from apc_env.core.merge import take_farms
from apc_env.core.records import as_record
from apc_env.core.slabs import call_threaded, parallel_tasks
from apc_env.core.state import CTL, FLAG
from apc_env.scenario import Scenario, load_scenario
from apc_env.scoring import step_reward

from . import fused as fused_kernels
from .allocation import (
    LOGIT_BOUND, SATURATED_DEMAND, cannot_follow, ccl_gain, ccl_update, check_action_mode, shares_to_demand,
)
from .state import copy_generator
from .observation import (
    REFERENCE_LAGS, ObservationLayout, action_to_demand, check_action, check_action_form, non_finite_error,
)

__all__ = [
    "FARM_INFO_KEYS", "INFO_KEYS", "INTERFACE_KEYWORDS", "REWARD_INFO_KEYS", "REWARD_INFO_KEYS_V0",
    "TURBINE_INFO_KEYS", "EpisodeBatch", "farm_model", "resolve", "reward_info_keys",
]

TURBINE_INFO_KEYS: tuple[str, ...] = (
    "power_w",
    "power_demand_w",
    "thrust_n",
    "rotor_speed_rpm",
    "pitch_deg",
    "gen_torque_nm",
    "wind_speed_m_s",
    "wind_speed_est_m_s",
    "available_power_w",
    "saturated",
    "in_service",
)
"""Per-turbine ``info`` entries (arrays of length N)."""
FARM_INFO_KEYS: tuple[str, ...] = ("farm_power_w", "farm_reference_w", "time_s")
"""Farm ``info`` entries (floats)."""
INFO_KEYS: tuple[str, ...] = TURBINE_INFO_KEYS + FARM_INFO_KEYS
"""The measurement ``info`` keys; with the reward terms of the env's version
(:func:`reward_info_keys`) they are the keys after reset (reward terms zero) and at every
step: the same keys at both, as clients that size their specs from ``reset()`` (TorchRL) need."""
REWARD_INFO_KEYS_V0: tuple[str, ...] = ("reward_tracking", "reward_thrust")
"""The reward terms of v0."""
REWARD_INFO_KEYS: tuple[str, ...] = (
    "reward_tracking", "reward_gate", "reward_thrust_spread", "reward_thrust_rate", "reward_pitch",
)
"""The reward terms of v1 (:func:`apc_env.scoring.step_reward`)."""


INTERFACE_KEYWORDS: tuple[str, ...] = ("version", "privileged", "action_mode")
"""The env keywords that change what a policy sees and sends, not the episodes: a reference policy
run on the same episodes (the score's anchor) drops them."""


def reward_info_keys(version: int) -> tuple[str, ...]:
    """The reward-term ``info`` keys of an env version: the one list of them."""
    return REWARD_INFO_KEYS_V0 if version == 0 else REWARD_INFO_KEYS

_RAD_S_TO_RPM = 30.0 / math.pi
_RAD_TO_DEG = 180.0 / math.pi
_MODELS: dict[SimParams, FarmModel] = {}


def farm_model(sim: SimParams) -> FarmModel:
    """One :class:`FarmModel` per :class:`SimParams`, shared (it holds no episode state)."""
    model = _MODELS.get(sim)
    if model is None:
        model = _MODELS[sim] = FarmModel(sim)
    return model


def resolve(scenario: Any, sim: SimParams | None, overrides: dict[str, Any]) -> tuple[Scenario, SimParams]:
    """The base scenario with overrides, and simulation parameters with its control step."""
    base = load_scenario(scenario, **overrides)
    if sim is None:
        default = SimParams()
        sim = default if default.control_dt_s == base.control_dt_s else SimParams(control_dt_s=base.control_dt_s)
    elif not isinstance(sim, SimParams):
        raise ValueError(f"sim: expected a SimParams or None, got {type(sim).__name__}")
    if abs(sim.control_dt_s - base.control_dt_s) > 1e-12:
        raise ValueError(
            f"control_dt_s: scenario '{base.name}' has {base.control_dt_s:g} s but sim has {sim.control_dt_s:g} s"
        )
    return base, sim


def farm_bases(base: Scenario | Sequence[Scenario], num: int) -> list[Scenario]:
    """One base scenario per farm: ``base`` for all, or the sequence of ``num`` given (ValueError
    unless they share the farm layout and the control step, which one batch needs)."""
    if isinstance(base, Scenario):
        return [base] * num
    bases = list(base)
    if len(bases) != num or not all(isinstance(b, Scenario) for b in bases):
        raise ValueError(f"scenario: a batch of {num} farms takes one scenario or a list of {num}, got {len(bases)}")
    first = bases[0]
    xy = first.layout.xy_m()
    for b in {id(b): b for b in bases}.values():  # each distinct base once
        if b.control_dt_s != first.control_dt_s:
            raise ValueError(f"scenario: {first.name} and {b.name} differ in control step; run them apart")
        if b is not first and not np.array_equal(b.layout.xy_m(), xy):
            raise ValueError(f"scenario: {first.name} and {b.name} have different farm layouts; run them apart")
    return bases


class EpisodeBatch:
    """``num`` episodes of one (possibly randomised) scenario, or of one scenario per farm, stepping together.

    ``base``: one scenario for every farm, or a sequence of ``num`` (farm b plays ``base[b]``):
    they must share the farm layout and the control step; each farm has its own episode
    length (``n_steps`` (B,)), set points (interpolated or held) and SCADA measurement model,
    and draws its concrete scenario from its own base, so farm b runs exactly as in a batch of
    its scenario alone. The leaderboard steps all scenarios of a layout and episode length as
    one batch, and training steps its scenario mix as one.

    Arrays: ``steps`` (B,) control steps since each episode's reset; ``reference`` the farm
    set points (:class:`ReferenceTable`); ``scada`` the turbine measurements the observation
    shows (:class:`Scada`); the reward terms of the last step
    (``reward_terms``, keyed by :func:`reward_info_keys`).

    ``version`` selects the observation and the reward: 1 (``WakedFarm-v1``) the score's
    per-step form (:func:`apc_env.scoring.step_reward`); 0 (``WakedFarm-v0``) the squared
    tracking error plus ``thrust_weight`` times the thrust spread. ``privileged`` adds the
    privileged features to the observation (v1 only).

    ``action_mode`` (:mod:`.allocation`) selects what an action is: ``"demand"`` (the default)
    normalised power demands; ``"shares"`` one logit per turbine whose softmax shares of the
    next set point are water-filled under the estimated available powers; ``"shares_ccl"`` the
    same, of the next set point plus N u_P, u_P the CCL integrator the batch keeps per farm
    (``ccl_u_w``, zero at reset, saved by :meth:`state_dict`).

    ``fused`` (default: with the compiled core, for farms of at most
    :data:`.fused.MAX_FARM_TURBINES` turbines) computes the reward, the set points and the
    observation after each step in the compiled kernels of :mod:`.fused`, bitwise equal to
    the numpy methods here, which stay as their reference (``fused=False``).
    """

    def __init__(
        self,
        base: Scenario | Sequence[Scenario],
        sim: SimParams,
        num: int,
        thrust_weight: float = 0.0,
        version: int = 1,
        privileged: bool = False,
        fused: bool | None = None,
        action_mode: str = "demand",
    ) -> None:
        if int(num) != num or num < 1:
            raise ValueError(f"num_envs: must be a positive integer, got {num}")
        thrust_weight = float(thrust_weight)
        if not math.isfinite(thrust_weight) or thrust_weight < 0:
            raise ValueError(f"thrust_weight: must be finite and >= 0, got {thrust_weight}")
        if version != 0 and thrust_weight:
            raise ValueError("thrust_weight: only v0 has it; v1's reward is the score's per-step form")
        self.bases = farm_bases(base, int(num))
        self.base = base = self.bases[0]
        self.model = farm_model(sim)
        self.num = int(num)
        self.n_turbines = n = base.n_turbines
        self.n_steps = np.array([b.n_steps for b in self.bases], dtype=np.int64)
        """(B,) each farm's episode length in control steps."""
        self.max_steps = int(self.n_steps.max())
        self.control_dt_s = base.control_dt_s
        self.episode_s = np.array([b.episode_s for b in self.bases])
        self.rated_power_w = self.model.sim.turbine.rated_power_w
        self.farm_rated_w = n * self.rated_power_w
        self.thrust_weight = thrust_weight
        self.version = int(version)
        self.action_mode = check_action_mode(action_mode, self.version)
        self.layout = ObservationLayout(n, self.rated_power_w, self.control_dt_s, version=version, privileged=privileged)
        self.reward_keys = reward_info_keys(self.version)
        self.reward_terms: dict[str, np.ndarray] = {k: np.zeros(int(num)) for k in self.reward_keys}
        self.turbine_xy_m = base.layout.xy_m()
        self.time_grid_s = np.arange(self.max_steps + 1) * self.control_dt_s
        self.scenarios: list[Scenario] = list(self.bases)
        self.state: FarmState | None = None
        self.steps = np.zeros(self.num, dtype=np.int64)
        self.reference = ReferenceTable(self.bases, self.n_turbines * self.rated_power_w, self.control_dt_s)
        self.signal_start_step = np.zeros(self.num, dtype=np.int64)
        self.scada = Scada([b.measurement for b in self.bases], self.num, len(TURBINE_INFO_FOR_OBS), n,
                           self.control_dt_s)
        self.reward = np.zeros(self.num)
        self.farm_power_w = np.zeros(self.num)
        self.farm_reference_now_w = np.zeros(self.num)
        self._lags = np.array((0, *REFERENCE_LAGS, -1), dtype=np.int64)  # -1: the next step
        self._action_shape = (self.num, n)
        self.ccl_u_w = np.zeros(self.num)
        """(B,) the CCL integrator u_P (W per turbine) of ``action_mode="shares_ccl"``."""
        self._ccl_gain = ccl_gain(n, self.control_dt_s)
        self.saved_keys = self.EPISODE_STATE + (("ccl_u_w",) if self.action_mode == "shares_ccl" else ())
        """The attributes :meth:`state_dict` saves: :data:`EPISODE_STATE`, and the integrator in ``shares_ccl``."""
        fits = n <= fused_kernels.MAX_FARM_TURBINES
        if fused and not fits:
            raise ValueError(f"fused: the compiled adapters take farms of at most "
                             f"{fused_kernels.MAX_FARM_TURBINES} turbines, got {n}; pass fused=False")
        self.fused = (self.model.compiled_control and fits) if fused is None else bool(fused)
        self._obs_cache: np.ndarray | None = None
        if self.fused:
            self._fused_setup()

    def _fused_setup(self) -> None:
        """The constant arrays the compiled adapters (:mod:`.fused`) take, computed as the numpy path computes them."""
        from apc_env.scoring import GATE_LIMIT_PCT, GATE_REWARD_PER_PCT, LOAD_TERMS

        spread, rate, pitch = LOAD_TERMS
        dt = self.control_dt_s
        self._reward_plan = as_record(fused_kernels.RewardPlan(
            power_row=CTL["power_w"], thrust_row=CTL["thrust_n"], pitch_row=CTL["pitch_rad"],
            err_pct_per_w=100.0 / self.farm_rated_w, gate_coef=-GATE_REWARD_PER_PCT, gate_limit_pct=GATE_LIMIT_PCT,
            spread_coef=-(spread.weight / spread.step_scale), rate_coef=-(rate.weight / rate.step_scale),
            pitch_coef=-(pitch.weight / pitch.step_scale), kn_per_n_per_s=1e-3 / dt, per_s=1.0 / dt,
            deg_per_rad=_RAD_TO_DEG,
        ))
        exact = [(fused_kernels.SRC_FLAGS, FLAG[key]) if key in FLAG else (fused_kernels.SRC_CTL, CTL[key])
                 for key in TURBINE_INFO_FOR_OBS]
        self._scada_sources = np.array(exact, dtype=np.int64)  # what SCADA samples
        sources = [(fused_kernels.SRC_MEAS, k) for k in range(len(exact))] if self.scada.active else list(exact)
        if self.version >= 1:
            sources.append((fused_kernels.SRC_FLAGS, FLAG["in_service"]))
        if self.layout.privileged:
            sources += [(fused_kernels.SRC_CTL, CTL[k]) for k in PRIVILEGED_STATE_FIELDS]
        self._obs_plan = (np.array(sources, dtype=np.int64), np.ascontiguousarray(self.layout.inv_scale, dtype=np.float64),
                          self._lags, len(self.layout.farm_features))  # a fused.ObservationPlan, plain
        self._per_step = 1.0 / self.n_steps  # each farm's 1 / n_steps, as the numpy path divides
        self._no_meas = np.zeros((1, 1, 1, 1))  # no SCADA ring: the observation reads the state
        self._no_slots = np.zeros(self.num, dtype=np.int64)
        self._half_rated_w = 0.5 * self.rated_power_w  # as action_to_demand computes it
        shown = {k: sources[TURBINE_INFO_FOR_OBS.index(k)] for k in fused_kernels.SHARES_SOURCES[:3]}
        shown["in_service"] = (fused_kernels.SRC_FLAGS, FLAG["in_service"])
        self._shares_sources = np.array([shown[k] for k in fused_kernels.SHARES_SOURCES], dtype=np.int64)
        self._shares_consts = as_record(fused_kernels.SharesConstants(  # as the numpy path computes them
            gain=self._ccl_gain, dt_s=self.control_dt_s, rated_w=self.rated_power_w,
            blocked_w=self.rated_power_w * SATURATED_DEMAND))

    def _clock(self) -> tuple:
        """The fields of a :class:`.fused.Clock` (a plain tuple: the kernels take it so)."""
        return self.steps, self.signal_start_step, self.n_steps, self._per_step

    def _shown(self) -> tuple:
        """The fields of a :class:`.fused.Shown`: the SCADA's ring, or the state's blocks alone."""
        meas, slots = self.scada.ring_slots() if self.scada.active else (self._no_meas, self._no_slots)
        return self.state.ctl, self.state.flags, meas, slots

    # ------------------------------------------------------------------ saved state
    EPISODE_STATE: tuple[str, ...] = (
        "state", "steps", "signal_start_step", "reward_terms", "reward", "farm_power_w", "farm_reference_now_w",
        "_prev_thrust_n", "_prev_pitch_rad",
    )
    """The attributes that change during episodes (with ``scenarios``, the set points and the SCADA
    ring): what :meth:`state_dict` holds (``saved_keys``: with the integrator in ``shares_ccl``)."""

    def state_dict(self) -> dict[str, Any]:
        """The episodes now (live objects; :mod:`apc_env.envs.state` saves them); scenarios as dicts."""
        if self.state is None:
            raise RuntimeError("state_dict() before reset(): there are no episodes yet")
        return {"scenarios": [sc.to_dict() for sc in self.scenarios], "reference": self.reference.state_dict(),
                "scada": self.scada.state_dict(), **{k: getattr(self, k) for k in self.saved_keys}}

    def take_state(self, farms: np.ndarray) -> dict[str, Any]:
        """A :meth:`state_dict` of the farms ``farms`` (in that order, repeats allowed) made of new objects
        (arrays, generators): a batch of ``len(farms)`` farms of this scenario loads it and continues each
        farm exactly as this batch would, while both go on independently."""
        if self.state is None:
            raise RuntimeError("snapshot before reset(): there are no episodes yet")
        idx = np.asarray(farms, dtype=np.int64)
        if idx.ndim != 1 or idx.size == 0 or idx.min() < 0 or idx.max() >= self.num:
            raise ValueError(f"farms: expected a non-empty list of sub-env indices below {self.num}, got {farms!r}")
        taken = {k: getattr(self, k)[idx] for k in self.saved_keys if k not in ("state", "reward_terms")}
        # the drawn scenarios are frozen: shared, not converted (state_dict's dicts are for files)
        return {"scenarios": [self.scenarios[i] for i in idx], "reference": self.reference.take(idx),
                "scada": self.scada.take(idx), "state": take_farms(self.state, idx),
                "reward_terms": {k: v[idx] for k, v in self.reward_terms.items()}, **taken}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        """Continue the episodes of a :meth:`state_dict` (of a batch of the same size and scenario).

        The batch holds the given objects from then on (it steps them in place): load a copy to
        continue from the same state again (:meth:`take_state` makes one)."""
        if set(saved) != {"scenarios", "reference", "scada", *self.saved_keys}:
            raise ValueError(f"episode state: expected the keys scenarios, reference, scada, {', '.join(self.saved_keys)}")
        if len(saved["scenarios"]) != self.num or np.shape(saved["steps"]) != (self.num,):
            raise ValueError(f"episode state: saved for {len(saved['scenarios'])} farms, this batch has {self.num}")
        self.scenarios = [d if isinstance(d, Scenario) else Scenario.from_dict(d) for d in saved["scenarios"]]
        self._obs_cache = None
        for key in self.saved_keys:
            setattr(self, key, saved[key])
        self.reference.load_state_dict(saved["reference"])
        self.scada.load_state_dict(saved["scada"], self._turbine_measurements())

    # ------------------------------------------------------------------ reset
    def reset(self, rngs: list[np.random.Generator], mask: np.ndarray | None = None) -> None:
        """Start new episodes for all farms (``mask`` None) or the masked ones.

        ``rngs[b]`` is farm b's generator: it draws the concrete scenario, then the seed of
        the core's generator for inflow fluctuations.
        """
        if mask is not None and self.state is None and not np.all(mask):
            raise ValueError("reset mask: the first reset must reset every farm")
        self._obs_cache = None
        idx = np.arange(self.num) if mask is None else np.flatnonzero(mask)
        drawn, children, noise_seeds = [], [], []
        for b in idx:
            rng = rngs[b]
            sc = self.bases[b].draw(rng)
            seed = int(rng.integers(0, 2**63))
            children.append(np.random.default_rng(seed))
            noise_seeds.append(seed)
            self.scenarios[b] = sc
            self.reference.fill(b, sc)
            start = sc.reference.signal_start_s / self.control_dt_s
            self.signal_start_step[b] = math.ceil(start - 1e-9)
            drawn.append(sc)
        cond = farm_conditions(drawn, self.turbine_xy_m)
        demand = np.repeat(self.reference.at(np.zeros(idx.size, dtype=np.int64), idx)[:, None] / self.n_turbines,
                           self.n_turbines, axis=1)
        duration = self.episode_s[idx]
        if mask is None or np.all(mask):
            self.state = self.model.reset(cond, demand, rngs=children, duration_s=duration)
        else:
            self.state = self.model.reset_subset(self.state, mask, cond, demand, rngs=children, duration_s=duration)
        self.steps[idx] = 0
        # new arrays, not writes into the old ones: the last step's info and reward hold those
        self.reward_terms = {key: _zeroed(v, idx) for key, v in self.reward_terms.items()}
        self.reward = _zeroed(self.reward, idx)
        self.ccl_u_w = _zeroed(self.ccl_u_w, idx)
        self._prev_thrust_n = self.state.thrust_n.copy()
        self._prev_pitch_rad = self.state.pitch_rad.copy()
        self.farm_power_w = self.state.power_w.sum(axis=1)
        self.farm_reference_now_w = self._reference_at(self.steps)
        self.scada.reset(idx, noise_seeds, self._turbine_measurements())

    # ------------------------------------------------------------------ step
    def check_actions(self, action: Any, name: str = "action") -> np.ndarray:
        """``action`` as float64 of shape (B, N) (:func:`~.observation.check_action`)."""
        return check_action(action, self._action_shape, name)

    def step(self, action: np.ndarray) -> None:
        """Advance every farm one control step with checked actions (B, N) in [-1, 1] (clipped):
        demands, or shares (:meth:`shares_demand`), as ``action_mode`` says."""
        if self.action_mode == "demand":
            self._step_demand(action_to_demand(action, self.rated_power_w))
        elif self.fused:
            logits = np.empty(self._action_shape)
            fused_kernels.clip_logits(action, LOGIT_BOUND, logits)
            self._step_demand(self._shares_demand_fused(logits))
        else:
            self._step_demand(self.shares_demand(action))

    def shares_demand(self, action: np.ndarray) -> np.ndarray:
        """(B, N) power demands (W) of checked ``shares`` actions (B, N), from what the observation
        shows now (:mod:`.allocation`): the next set point, in ``shares_ccl`` plus N u_P with u_P the
        integrator advanced on the farm error now (which this call updates), split by the softmax
        weights over the turbines in service under their estimated available powers. The numpy
        reference of :meth:`_shares_demand_fused`."""
        self._check_running()  # before the integrator moves
        meas = self._shown_measurements()
        on = self._in_service()
        total = self.reference.at(np.minimum(self.steps + 1, self.n_steps))  # the observation's next set point
        if self.action_mode == "shares_ccl":
            blocked = cannot_follow(meas[_OBS_SATURATED] > 0.5, meas[_OBS_DEMAND], on, self.rated_power_w)
            started = self.steps >= self.signal_start_step
            self.ccl_u_w = ccl_update(self.ccl_u_w, self.farm_reference_now_w - self.farm_power_w,
                                      blocked.all(axis=1), started, self._ccl_gain, self.control_dt_s)
            total = total + self.n_turbines * self.ccl_u_w
        return shares_to_demand(action, total, meas[_OBS_AVAILABLE], on, self.rated_power_w)

    def _shares_demand_fused(self, logits: np.ndarray) -> np.ndarray:
        """:meth:`shares_demand` of clipped logits (B, N) (:func:`.fused.clip_logits`, overwritten) in one
        compiled pass (:func:`.fused.shares_demand`), bitwise: the exponentials are numpy's."""
        self._check_running()
        ccl = self.action_mode == "shares_ccl"
        u_next = np.empty(self.num) if ccl else self.ccl_u_w
        demand = np.empty(self._action_shape)
        fused_kernels.shares_demand(
            np.exp(logits, out=logits), self._shown(), self._shares_sources, self._clock(), self.farm_reference_now_w,
            self.farm_power_w, self.reference.arrays(), self._shares_consts, ccl, self.ccl_u_w, u_next, demand,
        )
        self.ccl_u_w = u_next  # a new array (shares_ccl): a saved state's is never written into
        return demand

    def step_actions(self, action: Any, name: str = "action") -> None:
        """:meth:`check_actions` then :meth:`step` (:meth:`try_step_actions`, one compiled pass with
        the compiled adapters)."""
        if not self.try_step_actions(check_action_form(action, self._action_shape, name)):
            raise non_finite_error(name)

    def try_step_actions(self, action: np.ndarray) -> bool:
        """:meth:`step` with actions of the right form (real numbers of shape (B, N),
        :func:`~.observation.check_action_form`): False, and nothing stepped, if one is NaN or inf.
        With the compiled adapters the finiteness test and the conversion to demands are one
        compiled pass (:func:`.fused.actions_to_demand`, the same bits as :func:`~.observation.action_to_demand`;
        in the shares modes :func:`.fused.clip_logits` and :func:`.fused.shares_demand`)."""
        if not self.fused:
            if not np.isfinite(action).all():
                return False
            self.step(action.astype(np.float64, copy=False))
            return True
        if action.dtype != np.float64 and action.dtype != np.float32:
            action = action.astype(np.float64)
        if self.action_mode != "demand":  # the shares: the clip and test compiled, then the exp, then the split
            logits = np.empty(self._action_shape)
            if not fused_kernels.clip_logits(action, LOGIT_BOUND, logits):
                return False
            self._step_demand(self._shares_demand_fused(logits))
            return True
        demand = np.empty(self._action_shape)
        if not fused_kernels.actions_to_demand(action, self._half_rated_w, demand):
            return False
        self._step_demand(demand)
        return True

    def _check_running(self) -> None:
        """RuntimeError, naming the farms, if an episode has ended."""
        if _max(self.steps - self.n_steps) >= 0:
            ended = np.flatnonzero(self.steps >= self.n_steps).tolist()
            raise RuntimeError(f"step() after the end of an episode (farms {ended}): reset first")

    def _step_demand(self, demand: np.ndarray) -> None:
        """Advance every farm one control step with power demands (B, N) (W)."""
        self._check_running()
        state = self.model.step(self.state, demand)
        self._obs_cache = None
        if self.fused and self.version >= 1:
            self._after_step_fused(state)
            return
        self.steps += 1
        power = _add(state.power_w, axis=1)
        ref = self._reference_at(self.steps)
        if self.version == 0:
            self._reward_v0(ref - power, state.thrust_n)
        else:
            terms = step_reward(
                ref - power, self.farm_rated_w, state.thrust_n, self._prev_thrust_n,
                state.pitch_rad * _RAD_TO_DEG, self._prev_pitch_rad * _RAD_TO_DEG, self.control_dt_s,
            )
            self.reward = terms.pop("reward")
            self.reward_terms = terms
        self._prev_thrust_n = state.thrust_n.copy()
        self._prev_pitch_rad = state.pitch_rad.copy()
        self.farm_power_w = power
        self.farm_reference_now_w = ref
        self.scada.push(self._turbine_measurements())

    def _after_step_fused(self, state: FarmState) -> None:
        """:meth:`step`'s bookkeeping after the core in the compiled kernels (v1), into new arrays
        as the numpy path makes them; the observation is computed too and kept for :meth:`observation`."""
        num = self.num
        # two new blocks, their rows the step's arrays: no one writes into them later
        farm = np.empty((3 + fused_kernels.N_REWARD_TERMS, num))
        power, ref, reward, terms = farm[0], farm[1], farm[2], farm[3:]
        prev_thrust, prev_pitch = np.empty((2, *self._action_shape))
        out = (self._prev_thrust_n, self._prev_pitch_rad, prev_thrust, prev_pitch, power, ref, reward, terms)
        clock, reference, plan = self._clock(), self.reference.arrays(), self._reward_plan
        threads = self.model.threads(num)
        obs = None
        if not self.scada.active:  # both kernels in one call
            obs = np.empty((num, self.layout.size), np.float32)
            args = (self._shown(), clock, reference, plan, out, self._obs_plan, obs)
            if threads > 1:
                call_threaded(threads, fused_kernels.after_step_observe_parallel, *args, parallel_tasks(threads))
            else:
                fused_kernels.after_step_observe(*args)
        elif threads > 1:
            call_threaded(threads, fused_kernels.after_step_parallel, state.ctl, clock, reference, plan, out,
                          parallel_tasks(threads))
        else:
            fused_kernels.after_step(state.ctl, clock, reference, plan, out)
        self._prev_thrust_n, self._prev_pitch_rad = prev_thrust, prev_pitch
        self.farm_power_w, self.farm_reference_now_w, self.reward = power, ref, reward
        self.reward_terms = dict(zip(self.reward_keys, terms))
        if self.scada.active:  # else the observation reads the state itself
            self.scada.push_compiled(state.ctl, state.flags, self._scada_sources)
        self._obs_cache = self._observation_fused() if obs is None else obs

    def _reward_v0(self, error_w: np.ndarray, thrust_n: np.ndarray) -> None:
        """v0's reward: -(e / (N P_rated))^2 - thrust_weight * std(F_T) / 1e6 N."""
        err = error_w * (1.0 / self.farm_rated_w)
        tracking = -(err * err)
        if self.thrust_weight:
            dev = thrust_n - _add(thrust_n, axis=1, keepdims=True) * (1.0 / self.n_turbines)
            std = np.sqrt(_add(dev * dev, axis=1) * (1.0 / self.n_turbines))  # population std
            thrust = (-self.thrust_weight * 1e-6) * std
        else:
            thrust = np.zeros(self.num)
        self.reward_terms = {"reward_tracking": tracking, "reward_thrust": thrust}
        self.reward = tracking + thrust

    def _reference_at(self, steps: np.ndarray) -> np.ndarray:
        """The received farm set point of every farm at its given step (B,) or steps (B, K)."""
        return self.reference.at(steps)

    def _shown_measurements(self) -> list[np.ndarray]:
        """The per-turbine measurements the observation shows now (TURBINE_INFO_FOR_OBS order): the
        SCADA's, or the state's when there is no SCADA (the compiled step then leaves the SCADA alone)."""
        return self.scada.measurements() if self.scada.active else self._turbine_measurements()

    def _turbine_measurements(self) -> list[np.ndarray]:
        """The per-turbine measurements of the observation, exact and now (SCADA delays and noises them)."""
        s = self.state
        return [getattr(s, k) for k in TURBINE_INFO_FOR_OBS]

    @property
    def truncated(self) -> np.ndarray:
        """(B,) True where the episode has reached its last step."""
        return self.steps >= self.n_steps

    # ------------------------------------------------------------------ outputs
    def observation(self) -> np.ndarray:
        """The (B, D) float32 observation of every farm now (a new array)."""
        if self._obs_cache is not None:
            obs, self._obs_cache = self._obs_cache, None
            return obs
        if self.fused:
            return self._observation_fused()
        return self._observation_numpy()

    def _observation_fused(self) -> np.ndarray:
        """:meth:`observation` in one compiled pass (:func:`.fused.observation`)."""
        out = np.empty((self.num, self.layout.size), np.float32)
        args = (self._shown(), self._clock(), self.reference.arrays(), self._obs_plan, self.farm_power_w, out)
        threads = self.model.threads(self.num)
        if threads > 1:
            call_threaded(threads, fused_kernels.observation_parallel, *args, parallel_tasks(threads))
        else:
            fused_kernels.observation(*args)
        return out

    def _observation_numpy(self) -> np.ndarray:
        """:meth:`observation`, the numpy reference."""
        s = self.state
        refs = self._reference_at(np.clip(self.steps[:, None] - self._lags, 0, self.n_steps[:, None]))  # now, lags, next
        farm = np.empty((self.num, len(self.layout.farm_features)))
        farm[:, 0] = refs[:, 0]  # reference now
        farm[:, 1] = self.farm_power_w
        np.subtract(refs[:, 0], self.farm_power_w, out=farm[:, 2])
        farm[:, 3:6] = refs[:, 1:4]  # lags 1, 10, 50
        np.multiply(self.steps, 1.0 / self.n_steps, out=farm[:, 6])  # each farm's own length
        np.greater_equal(self.steps, self.signal_start_step, out=farm[:, 7], casting="unsafe")
        turbine = self.scada.measurements()
        if self.version >= 1:
            farm[:, 8] = refs[:, 4]  # the reference the next step is scored against
            turbine.append(self._in_service())
        if self.layout.privileged:
            turbine += [getattr(s, k) for k in PRIVILEGED_STATE_FIELDS]
        return self.layout.pack(turbine, farm)

    def _in_service(self) -> np.ndarray:
        """(B, N) in-service flags of the turbines: a real farm controller is told at once."""
        return self.state.in_service

    def info_arrays(self) -> dict[str, np.ndarray]:
        """``info`` as batched arrays without the reward terms: per-turbine (B, N), farm (B,).

        Views of the state's blocks, not copies: each control step writes new blocks and never
        into one that is still held (:meth:`FarmState.new_blocks`), and the farm arrays are new
        every step, so the arrays keep their values after later steps."""
        s = self.state
        info = _turbine_info(s.ctl, s.flags, _INFO_ROWS_LIVE)
        info["farm_power_w"] = self.farm_power_w
        info["farm_reference_w"] = self.farm_reference_now_w
        info["time_s"] = self.time_grid_s[self.steps]
        return {key: info[key] for key in INFO_KEYS}

    def info_single(self) -> dict[str, Any]:
        """``info`` of farm 0 of a batch of one (``INFO_KEYS``): arrays of length N and Python floats."""
        info = _turbine_info(self.state.ctl[:, 0], self.state.flags[:, 0], _INFO_ROWS_LIVE)  # views of farm 0
        info["farm_power_w"] = float(self.farm_power_w[0])
        info["farm_reference_w"] = float(self.farm_reference_now_w[0])
        info["time_s"] = float(self.time_grid_s[self.steps[0]])
        for key, value in self.reward_terms.items():
            info[key] = float(value[0])
        return info


_INFO_ROWS_LIVE: dict[str, int] = {
    "power_w": CTL["power_w"], "power_demand_w": CTL["power_demand_w"], "thrust_n": CTL["thrust_n"],
    "rotor_speed_rpm": CTL["rotor_speed_rad_s"], "pitch_deg": CTL["pitch_rad"], "gen_torque_nm": CTL["gen_torque_nm"],
    "wind_speed_m_s": CTL["wind_speed_m_s"], "wind_speed_est_m_s": CTL["wind_speed_est_m_s"],
    "available_power_w": CTL["available_power_w"],
}
"""The ``ctl`` row behind each per-turbine float ``info`` entry (rotor speed and pitch before their unit change)."""


def _turbine_info(ctl: np.ndarray, flags: np.ndarray, rows: dict[str, int]) -> dict[str, np.ndarray]:
    """The per-turbine ``info`` entries from a ``ctl`` block (its ``rows`` for each entry) and a flags block:
    rows of the blocks, rotor speed and pitch in rpm and degrees (new arrays), the two flags."""
    info = {key: ctl[row] for key, row in rows.items()}
    info["rotor_speed_rpm"] = info["rotor_speed_rpm"] * _RAD_S_TO_RPM
    info["pitch_deg"] = info["pitch_deg"] * _RAD_TO_DEG
    info["saturated"], info["in_service"] = flags[FLAG["saturated"]], flags[FLAG["in_service"]]
    return info
def _zeroed(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """A copy of ``values`` with the rows ``idx`` set to zero."""
    out = values.copy()
    out[idx] = 0.0
    return out


_max = np.maximum.reduce
_add = np.add.reduce  # the ufunc reduction without ndarray.sum's Python wrapper


TURBINE_INFO_FOR_OBS: tuple[str, ...] = (
    "power_w", "power_demand_w", "thrust_n", "rotor_speed_rad_s", "pitch_rad", "wind_speed_est_m_s",
    "available_power_w", "saturated",
)
"""The core state fields behind the observation's first eight per-turbine features, in order."""
_OBS_DEMAND, _OBS_AVAILABLE, _OBS_SATURATED = (TURBINE_INFO_FOR_OBS.index(k) for k in
                                               ("power_demand_w", "available_power_w", "saturated"))
PRIVILEGED_STATE_FIELDS: tuple[str, ...] = ("wind_speed_m_s", "rotor_speed_rad_s", "gen_speed_filt_rad_s", "gen_torque_nm")
"""The core state fields behind the privileged observation's features, in order."""
NOISY_MEASUREMENTS: tuple[str, ...] = ("power_w", "thrust_n", "wind_speed_est_m_s", "available_power_w")
"""The SCADA measurements that ``scada_noise`` perturbs: the transducer power, the thrust and wind estimates and
what is derived from them. Rotor speed and pitch come from encoders (exact here), the demand is the controller's
own command and the saturation flag a status bit."""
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


def farm_conditions(drawn: list[Scenario], turbine_xy_m: np.ndarray) -> FarmConditions:
    """The core's inputs for a list of drawn scenarios: wind, the direction turn and the outage."""
    winds = [sc.wind for sc in drawn]
    n = turbine_xy_m.shape[0]
    kw: dict[str, Any] = {}
    if any(w.turns for w in winds):
        profiles = [w.direction_profile() for w in winds]
        kw["direction_times_s"] = np.array([p[0] for p in profiles])
        kw["direction_deg"] = np.array([p[1] for p in profiles])
    if any(sc.outage is not None for sc in drawn):
        trips = np.full((len(drawn), n), np.inf)
        for b, sc in enumerate(drawn):
            if sc.outage is not None:
                trips[b, sc.outage.turbine] = sc.outage.time_s
        kw["trip_time_s"] = trips
    return FarmConditions(
        turbine_xy_m=np.broadcast_to(turbine_xy_m, (len(drawn), n, 2)),
        wind_speed_m_s=np.array([w.wind_speed_m_s for w in winds]),
        wind_direction_deg=np.array([w.wind_direction_deg for w in winds]),
        turbulence_intensity=np.array([w.turbulence_intensity for w in winds]),
        fluctuation_intensity=np.array([w.fluctuation_intensity for w in winds]),
        **kw,
    )
