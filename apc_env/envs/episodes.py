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

from apc_env.core import FarmState, SimParams
from apc_env.core.merge import take_farms
from apc_env.scenario import Scenario
from apc_env.scoring import REWARD_TERMS, step_reward

from . import fused as fused_kernels
from . import fused_shares
from .allocation import LOGIT_BOUND, cannot_follow, ccl_gain, ccl_update, check_action_mode, shares_to_demand
from .draws import farm_bases, farm_conditions, farm_model
from .fused_adapters import CompiledAdapters
from .info import FARM_INFO_KEYS, INFO_KEYS, TURBINE_INFO_KEYS, turbine_info
from .observation import PRIVILEGED_STATE_FIELDS, REFERENCE_LAGS, TURBINE_INFO_FOR_OBS, ObservationLayout, action_to_demand
from .reference import ReferenceTable
from .scada import Scada

__all__ = [
    "FARM_INFO_KEYS", "INFO_KEYS", "INTERFACE_KEYWORDS", "REWARD_INFO_KEYS", "REWARD_INFO_KEYS_V0",
    "TURBINE_INFO_KEYS", "EpisodeBatch", "reward_info_keys",
]

REWARD_INFO_KEYS_V0: tuple[str, ...] = ("reward_tracking", "reward_thrust")
"""The reward terms of v0."""
REWARD_INFO_KEYS: tuple[str, ...] = REWARD_TERMS
"""The reward terms of v1 (:data:`apc_env.scoring.REWARD_TERMS`, :func:`apc_env.scoring.step_reward`)."""


INTERFACE_KEYWORDS: tuple[str, ...] = ("version", "privileged", "action_mode")
"""The env keywords that change what a policy sees and sends, not the episodes: a reference policy
run on the same episodes (the score's anchor) drops them."""


def reward_info_keys(version: int) -> tuple[str, ...]:
    """The reward-term ``info`` keys of an env version: the one list of them."""
    return REWARD_INFO_KEYS_V0 if version == 0 else REWARD_INFO_KEYS


_RAD_TO_DEG = 180.0 / math.pi
_OBS_DEMAND, _OBS_AVAILABLE, _OBS_SATURATED = (TURBINE_INFO_FOR_OBS.index(k) for k in
                                               ("power_demand_w", "available_power_w", "saturated"))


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
        self.lags = np.array((0, *REFERENCE_LAGS, -1), dtype=np.int64)
        """The observation's reference lags: now, the three of the layout, and -1 (the next step)."""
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
        self._compiled = CompiledAdapters(self) if self.fused else None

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
    @property
    def action_shape(self) -> tuple[int, int]:
        """(B, N): the shape of the actions :meth:`step` takes."""
        return self._action_shape

    def step(self, action: np.ndarray, skip: np.ndarray | None = None) -> bool:
        """Advance every farm one control step: the one step entry of every env (single, vector, PettingZoo).

        ``action``: real numbers of shape (B, N) (:func:`~.observation.check_action_form`), in [-1, 1]
        (clipped): demands, or shares (:meth:`shares_demand`), as ``action_mode`` says. False, and
        nothing stepped, if one is NaN or inf: the caller names the action in its error. ``skip`` (B,)
        bool: farms whose episode has ended and that the caller resets next (the vector env's
        ``NEXT_STEP`` autoreset): their actions are tested but ignored (stepped as 0, the step
        discarded by the reset); all skipped, nothing steps.
        """
        if skip is not None:
            action = action.astype(np.float64)  # a copy: the caller's array stays as it was
            if not np.isfinite(action).all():
                return False
            if skip.all():
                return True
            action[skip] = 0.0
            self.steps[skip] = 0  # their episode is over
        demand = self._demand(action)
        if demand is None:
            return False
        self._advance(demand)
        return True

    def _demand(self, action: np.ndarray) -> np.ndarray | None:
        """(B, N) power demands (W) of actions of the right form, or None at a NaN or inf. With the compiled
        adapters the finiteness test and the conversion are one compiled pass (:func:`.fused.actions_to_demand`,
        the same bits as :func:`~.observation.action_to_demand`; in the shares modes
        :func:`.fused_shares.clip_logits`, the C library's exp (:func:`apc_env.core.ufuncs.exp`), then :func:`.fused_shares.shares_demand`)."""
        if not self.fused:
            if not np.isfinite(action).all():
                return None
            action = action.astype(np.float64, copy=False)
            if self.action_mode == "demand":
                return action_to_demand(action, self.rated_power_w)
            return self.shares_demand(action)
        if action.dtype != np.float64 and action.dtype != np.float32:
            action = action.astype(np.float64)
        out = np.empty(self._action_shape)
        if self.action_mode == "demand":
            return out if fused_kernels.actions_to_demand(action, self._compiled.half_rated_w, out) else None
        if not fused_shares.clip_logits(action, LOGIT_BOUND, out):
            return None
        return self._compiled.shares_demand(out)

    def shares_demand(self, action: np.ndarray) -> np.ndarray:
        """(B, N) power demands (W) of finite float64 ``shares`` actions (B, N), from what the observation
        shows now (:mod:`.allocation`): the next set point, in ``shares_ccl`` plus N u_P with u_P the
        integrator advanced on the farm error now (which this call updates), split by the softmax
        weights over the turbines in service under their estimated available powers. The numpy
        reference of :meth:`.CompiledAdapters.shares_demand`."""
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

    def _check_running(self) -> None:
        """RuntimeError, naming the farms, if an episode has ended."""
        if _max(self.steps - self.n_steps) >= 0:
            ended = np.flatnonzero(self.steps >= self.n_steps).tolist()
            raise RuntimeError(f"step() after the end of an episode (farms {ended}): reset first")

    def _advance(self, demand: np.ndarray) -> None:
        """Advance every farm one control step with power demands (B, N) (W): the core, then the reward,
        the set points and the measurements (compiled in one pass with the compiled adapters, v1)."""
        self._check_running()
        state = self.model.step(self.state, demand)
        self._obs_cache = None
        if self.fused and self.version >= 1:
            self._obs_cache = self._compiled.after_step(state)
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
            return self._compiled.observation()
        return self._observation_numpy()

    def _observation_numpy(self) -> np.ndarray:
        """:meth:`observation`, the numpy reference."""
        s = self.state
        refs = self._reference_at(np.clip(self.steps[:, None] - self.lags, 0, self.n_steps[:, None]))  # now, lags, next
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
        info = turbine_info(s.ctl, s.flags)
        info["farm_power_w"] = self.farm_power_w
        info["farm_reference_w"] = self.farm_reference_now_w
        info["time_s"] = self.time_grid_s[self.steps]
        return {key: info[key] for key in INFO_KEYS}

    def info_single(self) -> dict[str, Any]:
        """``info`` of farm 0 of a batch of one (``INFO_KEYS``): arrays of length N and Python floats."""
        info = turbine_info(self.state.ctl[:, 0], self.state.flags[:, 0])  # views of farm 0
        info["farm_power_w"] = float(self.farm_power_w[0])
        info["farm_reference_w"] = float(self.farm_reference_now_w[0])
        info["time_s"] = float(self.time_grid_s[self.steps[0]])
        for key, value in self.reward_terms.items():
            info[key] = float(value[0])
        return info


def _zeroed(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """A copy of ``values`` with the rows ``idx`` set to zero."""
    out = values.copy()
    out[idx] = 0.0
    return out


_max = np.maximum.reduce
_add = np.add.reduce  # the ufunc reduction without ndarray.sum's Python wrapper
