"""The single-agent Gymnasium env: one agent sets the power demands of all turbines."""

from __future__ import annotations

import copy
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from apc_env.core import SimParams
from apc_env.scenario import Scenario

from .draws import resolve
from .episodes import EpisodeBatch
from .observation import ObservationLayout, check_action_form, non_finite_error
from .render import RENDER_MODES, FarmRenderer, check_render_mode
from .state import copy_generator

__all__ = ["WakedFarmEnv"]


class WakedFarmEnv(gym.Env):
    """Active power control of a waked wind farm (``apc_env/WakedFarm-v1``; ``-v0`` below).

    ## Description

    A farm of N NREL 5 MW turbines (3 x 3 at 5 D in the paper's scenarios, after Gonzalez
    Silva et al., ECC 2021) must follow the grid operator's farm set point while wakes
    starve the downstream rows, and keep its structural loads low and balanced. Every
    control step (0.1 s) the agent sets the power demand of each turbine; each turbine's own
    torque and pitch controllers then follow its demand as far as the wind allows (a turbine
    that cannot is *saturated*). The physics is :class:`apc_env.core.FarmModel`; this class
    only translates. The benchmark's primary score is in :mod:`apc_env.scoring`.

    ## Action Space

    ``Box(-1, 1, (N,), float32)`` in every action mode (``action_mode``, default
    ``"demand"``); finite values outside [-1, 1] are clipped; a wrong shape, NaN or inf raises
    ``ValueError``.

    - ``"demand"``: the normalised power demand of each turbine, demand_i = (a_i + 1) / 2 *
      P_rated with P_rated = 5 MW, so -1 asks for nothing and 1 for rated power.
      ``observation.demand_to_action`` and ``action_to_demand`` convert.
    - ``"shares"``: one logit per turbine, a_i in [-1, 1] (the allocation action,
      :mod:`apc_env.envs.allocation`). Turbine i's weight is exp(a_i), the softmax over the
      turbines in service, so the largest weight is at most e^2 (7.4) times the smallest (the
      equal-thrust split of ``teq_ccl`` sits within +-0.2 of zero). The set point the next
      step is scored against (F + 8 below) is split by the weights and water-filled under
      each turbine's estimated available power as the observation shows it (6 N + i): a
      share above its cap is held at the cap and the excess goes to the others, until none
      exceeds its cap or all are capped. The demands sum to the set point whenever it fits
      under the caps; zero logits give the uniform split, so tracking holds by construction
      and the agent learns the balancing. A set point above the caps' sum is shared by the
      weights on top of the caps (each demand clipped to P_rated).
    - ``"shares_ccl"``: ``"shares"`` of the next set point plus N u_P, u_P the paper's CCL
      integrator on the farm error now (u_P(k) = u_P(k-1) + K_I e(k) T_s, K_I = 1 / (T_s N),
      its eq. 10, with its anti-windup: :func:`~apc_env.envs.allocation.ccl_update`, the law
      ``baselines.ccl`` runs too), which the env keeps per episode (zero at reset,
      integrating from the signal start, saved by ``state_dict``).

    ## Observation Space

    v1: ``Box(float32, (9 N + 9,))``, feature-major (feature k of turbine i at index k N + i),
    built and decoded by :class:`~apc_env.envs.observation.ObservationLayout`
    (``env.unwrapped.obs_layout.decode(obs)`` gives SI values); F = 9 N:

    =========  ==========================  ==========  ===============  ===========
    index      observation                 unit        divided by       bounds
    =========  ==========================  ==========  ===============  ===========
    0 N + i    electrical power            W           P_rated          [0, 10]
    1 N + i    power demand (applied)      W           P_rated          [0, 1]
    2 N + i    rotor thrust                N           1e6              [-10, 10]
    3 N + i    rotor speed                 rad/s       12.1 rpm         [0, 10]
    4 N + i    blade pitch                 rad         30 deg           [0, 3]
    5 N + i    estimated wind speed        m/s         25 m/s           [-10, 10]
    6 N + i    available power (est.)      W           P_rated          [-10, 1]
    7 N + i    saturated                   0/1         --               [0, 1]
    8 N + i    in service                  0/1         --               [0, 1]
    F          farm set point now          W           N P_rated        [0, 1]
    F + 1      farm power                  W           N P_rated        [0, 10]
    F + 2      farm error, set point-power W           N P_rated        [-10, 10]
    F + 3      set point 1 step ago        W           N P_rated        [0, 1]
    F + 4      set point 10 steps ago      W           N P_rated        [0, 1]
    F + 5      set point 50 steps ago      W           N P_rated        [0, 1]
    F + 6      time / episode length       --          --               [0, 1]
    F + 7      signal started (t >= t_s)   0/1         --               [0, 1]
    F + 8      set point of the next step  W           N P_rated        [0, 1]
    =========  ==========================  ==========  ===============  ===========

    **Timing**: the observation at step k holds the set point that step k+1's power is
    scored against (F + 8), as a farm receives its set point before the interval it applies
    to. Lags reaching before the episode start repeat the set point at t = 0. In scenarios
    with a ``measurement`` block the turbine features are the SCADA's (delayed, noisy) and
    the set point arrives every T s (held); the farm power and the flags are exact. The
    bounds are physical where the quantity is bounded and generous (+-10) where it is not.
    ``privileged=True`` appends the true rotor winds, the exact rotor speeds and each
    turbine's speed-filter and torque states (for the privileged reference controller).

    ## Rewards

    v1: the primary score's per-step form (:func:`apc_env.scoring.step_reward`), with
    e = set point - farm power after the step, in % of the farm's rating:
    r = -|e| - 20 max(|e| - 2, 0) - 0.5 std(F)/20 kN - 0.25 mean|dF/dt|/(10 kN/s)
    - 0.25 mean|d pitch/dt|/(0.1 deg/s). Each term is in ``info``: ``reward_tracking``,
    ``reward_gate``, ``reward_thrust_spread``, ``reward_thrust_rate``, ``reward_pitch``.
    It is linear in the tracking error, so episodes that cannot track (the reference above
    what the wind gives) cost in proportion, not quadratically.

    ## Starting State

    ``reset(seed)`` draws the concrete scenario from ``self.np_random`` (wind, reference
    signal, turn, outage; only for scenarios with a ``randomize`` block) and the seeds of
    the inflow fluctuations and SCADA noise; ``reset()`` without a seed continues the
    generator. The farm starts at the steady state (wakes included) of the set point at
    t = 0 dispatched uniformly over the N turbines. ``options`` is accepted and ignored.
    ``env.unwrapped.scenario`` is the drawn scenario, ``env.unwrapped.base_scenario`` the
    one given.

    ## Episode End

    Never terminates. Truncates after ``scenario.n_steps`` = episode_s / 0.1 s steps
    (10,000 for the paper's 1000 s), so no ``TimeLimit`` wrapper is registered.

    ## Info

    After reset and every step: per turbine (arrays of length N) ``power_w``,
    ``power_demand_w``, ``thrust_n``, ``rotor_speed_rpm``, ``pitch_deg``,
    ``gen_torque_nm``, ``wind_speed_m_s`` (true rotor-effective), ``wind_speed_est_m_s``,
    ``available_power_w``, ``saturated``, ``in_service``; farm floats ``farm_power_w``,
    ``farm_reference_w``, ``time_s``; and the reward terms of the version (0.0 after reset,
    so that reset and step have the same keys). ``info`` is exact (SCADA effects are in the
    observation only). Turbine positions: ``env.unwrapped.turbine_xy_m`` (N, 2), m.

    ## Snapshot and restore

    ``snap = env.unwrapped.snapshot()`` copies the episode now; ``env.unwrapped.restore(snap)``
    continues from it, in this env or another of the same scenario, as often as wanted (the
    snapshot is not changed). A restored env replays the same observations, rewards,
    truncations and infos to the bit for the same actions (``tests/test_env_state.py``),
    because the snapshot holds everything the future depends on:

    - the core's farm state: rotor, generator-filter, torque, pitch and estimator states,
      the wake clocks and each rotor's Ct / turbulence history (the delayed wakes), the
      episode's inflow-fluctuation and wake-turbulence series, direction profile and trip times;
    - the drawn scenario and its set-point table (the future reference signal, held set
      points included);
    - the SCADA ring of delayed measurements and the noise generator with its drawn block;
    - the step counters, last rewards and thrust/pitch of the last step (the rate terms);
    - the env's generator (``np_random``), which draws the next episode at ``reset()``.

    Not in it: the render history. ``state_dict()`` / ``load_state_dict()`` are the same content as live objects,
    which the env goes on stepping in place (for saving with :mod:`apc_env.envs.state`, as
    training checkpoints do); ``load_state_dict`` takes ownership of what it is given. The
    vector env's ``snapshot(farms)`` also takes chosen sub-envs, replicated, for planners.

    ## Arguments

    ``gymnasium.make("apc_env/WakedFarm-v1", scenario="paper_13", render_mode=None,
    sim=None, privileged=False, **overrides)``

    - ``scenario``: a name from ``apc_env.scenario.list_scenarios()``, a YAML path or a
      :class:`~apc_env.scenario.Scenario`.
    - overrides (``apc_env.scenario.OVERRIDE_KEYS``): ``wind_speed_m_s``,
      ``wind_direction_deg``, ``turbulence_intensity``, ``fluctuation_intensity``,
      ``rows``, ``cols``, ``spacing_d``, ``episode_s``, ``eval_start_s``, ... An unknown
      key raises ``ValueError`` naming it. Shortening ``episode_s`` below a scenario's
      ``eval_start_s`` needs ``eval_start_s`` too.
    - ``render_mode``: None, ``"rgb_array"`` or ``"human"`` (a window; without a display
      ``render()`` warns once and returns None).
    - ``sim``: :class:`~apc_env.core.SimParams` (models, clocks, ``backend="numba"`` or
      ``"numpy"``); default ``SimParams()``.
    - ``privileged``: the privileged observation (v1).
    - ``action_mode``: ``"demand"`` (default), ``"shares"`` or ``"shares_ccl"`` (v1; see Action
      Space).
    - ``version``: set by the registered id (1 or 0); ``thrust_weight`` (v0 only): weight of
      v0's thrust-spread penalty.

    ## Version History

    - v1: the observation adds each turbine's in-service flag and the set point of the next
      step; the reward is the primary score's per-step form; scenarios may turn the wind,
      trip a turbine, hold set points and delay the SCADA. Later, without a version bump, the
      ``action_mode`` argument (``"shares"``, ``"shares_ccl"``): Gymnasium bumps a version
      when results could change, and none can here: the default is the v1 action, bit for
      bit (the same code path), the spaces are v1's, and the new modes are chosen by name, as
      LunarLander-v2 added its wind options. A result in a shares mode is tied to its mode
      by the policy that needs it (a trained agent's config, a policy's ``env_kwargs``).
    - v0: initial: observation ``(8 N + 8,)`` (v1 without the in-service flags and the next
      set point), reward -(e / (N P_rated))^2 - thrust_weight * std_i(F_T,i) / 1e6 N with the
      two terms ``reward_tracking`` and ``reward_thrust`` in ``info``.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(
        self,
        scenario: str | Scenario | Any = "paper_13",
        *,
        thrust_weight: float = 0.0,
        render_mode: str | None = None,
        sim: SimParams | None = None,
        version: int = 1,
        privileged: bool = False,
        action_mode: str = "demand",
        **overrides: Any,
    ) -> None:
        base, sim = resolve(scenario, sim, overrides)
        self.render_mode = check_render_mode(render_mode)
        self._batch = EpisodeBatch(base, sim, 1, thrust_weight, version=version, privileged=privileged,
                                   action_mode=action_mode)
        n = base.n_turbines
        self.base_scenario = base
        self.obs_layout: ObservationLayout = self._batch.layout
        self.observation_space = self.obs_layout.space()
        self.action_space = spaces.Box(-1.0, 1.0, (n,), dtype=np.float32)
        self.turbine_xy_m = self._batch.turbine_xy_m
        self._n = n
        self._renderer: FarmRenderer | None = None
        self._history: deque | None = deque(maxlen=FarmRenderer.history_steps) if render_mode else None

    # ------------------------------------------------------------------ properties
    @property
    def scenario(self) -> Scenario:
        """The concrete scenario of the current episode (the base one before the first reset)."""
        return self._batch.scenarios[0]

    @property
    def model(self):
        """The shared :class:`apc_env.core.FarmModel`."""
        return self._batch.model

    @property
    def state(self):
        """The core's :class:`apc_env.core.FarmState` (a batch of one)."""
        return self._batch.state

    @property
    def n_turbines(self) -> int:
        return self._n

    @property
    def thrust_weight(self) -> float:
        return self._batch.thrust_weight

    @property
    def version(self) -> int:
        """The env version: 1 (``WakedFarm-v1``) or 0 (``WakedFarm-v0``)."""
        return self._batch.version

    @property
    def action_mode(self) -> str:
        """What an action is: ``"demand"``, ``"shares"`` or ``"shares_ccl"`` (see Action Space)."""
        return self._batch.action_mode

    @property
    def reward_info_keys(self) -> tuple[str, ...]:
        """The reward-term keys of ``info``."""
        return self._batch.reward_keys

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        b = self._batch
        b.reset([self.np_random])
        if self._history is not None:
            self._history.clear()
            self._record()
        return b.observation()[0], b.info_single()

    def step(self, action: Any):
        if self._batch.state is None:
            raise RuntimeError("step() before reset(): call reset() first")
        out = self.step_form(check_action_form(action, (self._n,)))
        if out is None:
            raise non_finite_error()
        return out

    def step_form(self, action: np.ndarray):
        """:meth:`step` with an action of the right form (real numbers of shape (N,),
        :func:`~.observation.check_action_form`), or None, and nothing stepped, if a value is NaN
        or inf: the PettingZoo env checks its agents' actions itself and steps through here, and
        names the agent. The finiteness test is the compiled conversion's (one pass)."""
        b = self._batch
        if not b.step(action.reshape(1, self._n)):
            return None
        if self._history is not None:
            self._record()
        return (
            b.observation()[0],
            float(b.reward[0]),
            False,
            bool(b.steps[0] >= b.n_steps[0]),
            b.info_single(),
        )

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: pass render_mode='rgb_array' to make()")
            return None
        if self._batch.state is None:
            raise RuntimeError("render() before reset(): call reset() first")
        if self._renderer is None:
            self._renderer = FarmRenderer(self.turbine_xy_m, self._batch.rated_power_w)
        if self.render_mode == "human":
            self._renderer.show(self._batch, 0, self._history)
            return None
        return self._renderer.frame(self._batch, 0, self._history)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def state_dict(self) -> dict[str, Any]:
        """The episode now and the generator: live objects, which the env goes on stepping in place
        (save them with :mod:`apc_env.envs.state`, or take a :meth:`snapshot` to come back to)."""
        return {"batch": self._batch.state_dict(), "np_random": self._np_random, "np_random_seed": self._np_random_seed}

    def snapshot(self) -> dict[str, Any]:
        """An independent copy of the episode now (the ``Snapshot and restore`` section of the class docstring)."""
        return {"batch": self._batch.take_state(np.zeros(1, dtype=np.int64)), "np_random": copy_generator(self._np_random),
                "np_random_seed": self._np_random_seed}

    def restore(self, snapshot: dict[str, Any]) -> None:
        """Continue from a :meth:`snapshot` of an env of the same scenario; the snapshot stays as it was."""
        self.load_state_dict(copy.deepcopy(snapshot))

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        """Continue from a :meth:`state_dict` (or a :meth:`snapshot`) of an env of the same scenario; the env
        then holds and steps the given objects (:meth:`restore` copies them first)."""
        if set(saved) != {"batch", "np_random", "np_random_seed"}:
            raise ValueError("env state: expected batch, np_random and np_random_seed")
        self._batch.load_state_dict(saved["batch"])
        self._np_random, self._np_random_seed = saved["np_random"], saved["np_random_seed"]

    def _record(self) -> None:
        b = self._batch
        self._history.append((b.time_grid_s[b.steps[0]], b.farm_reference_now_w[0], b.farm_power_w[0]))
