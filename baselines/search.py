"""The privileged search reference (``search``): the task's ceiling, measured by rolling the simulator forward.

Every ``replan_s`` it takes the env's exact state (:meth:`WakedFarmVectorEnv.snapshot` of
each farm, replicated once per candidate), rolls every candidate of every farm forward
``horizon_s`` in **one** batch of the native vector env (the true future reference, inflow,
wakes, events and SCADA noise: everything the simulator would do), scores each by the env's
own per-step reward terms (:func:`apc_env.scoring.step_reward`, the primary score's per-step
form) summed over the horizon, weighted by the score's marginal rates at the base's episode
(``objective="score"``, the shipped setting, :func:`score_weights`) or not (``"reward"``),
and keeps, per farm, the best; that candidate then acts until the next plan (receding
horizon). A candidate is a residual on a base policy (a non-learned baseline, given by name):

    demand_i = base_i + g (mean_on F - F_i) + delta_i,   at most c x available power

with F the **exact** thrusts (no SCADA delay or noise: the search may read the true state),
g a thrust-feedback gain in W/N and delta a zero-sum per-turbine offset, both summing to
zero over the turbines in service, so the farm total is the base's (where no cap binds; the
cap never cuts below the base's own demand). The base itself
(g = 0, delta = 0) is always candidate 0 and wins ties, so a plan never scores below the
base over its horizon. The gains are a fixed grid; the offsets are random shooting
(``offsets`` draws per plan, from the policy's own seeded generator), refined by
cross-entropy iterations (``cem_iterations``: each re-draws the gains and offsets around
the best ``elites`` of the last one).

It is privileged and ranked apart, with the oracle: no farm controller can read the
simulator's future. Its purpose is to bound the task from above where the oracle does not
(the oracle is below the best baselines in the laminar tiers).

The evaluation path hands it its envs through the planner hook: :func:`apc_env.evaluation.evaluate`
calls ``bind(envs)`` (the vector envs whose sub-envs, concatenated in order, are the rows of
every observation batch) before the first reset. Without ``bind`` it cannot act.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from apc_env.envs.episodes import REWARD_INFO_KEYS
from apc_env.envs.observation import demand_to_action
from apc_env.metrics import Trajectory, compute_metrics
from apc_env.scoring import LOAD_TERMS, thrust_spread_term

from .base import BaselinePolicy

__all__ = ["OBJECTIVES", "SearchParams", "SearchPolicy", "score_weights", "search_policy"]


OBJECTIVES = ("reward", "score")
"""How rollouts are scored (:attr:`SearchParams.objective`)."""
TERMS = REWARD_INFO_KEYS
"""The env's per-step reward terms, in the order of the objective's weights."""
CALIBRATION_KEYS = ("power_w", "thrust_n", "saturated", "in_service", "pitch_deg", "farm_power_w", "farm_reference_w",
                    "time_s")
"""The ``info`` a calibration episode records (what the score's metrics read)."""


def score_weights(metrics: dict[str, Any], thrust_rate_kn_s: float) -> np.ndarray:
    """The weights (one per reward term, :data:`TERMS`) that make the env's per-step reward the primary
    score's first-order form about an episode with these metrics.

    The score is 100 - 100 sum_k w_k ln(L_k + f_k) - 100 MAE: a change dL of a load changes it
    by -100 w_k dL / (L_k + f_k), a change of the MAE by -100 dMAE, while the reward weighs its
    per-step terms with fixed scales (:data:`apc_env.scoring.LOAD_TERMS`). Relative to the
    tracking term (weight 1, and the gate's hinge with it), the spread term then weighs
    step_scale / (S + f) (20 / (S + 1) for S in kN), the pitch term step_scale / (P + f), and the
    thrust-rate term, the reward's stand-in for the DEL, step_scale D / ((D + f) R), taking the
    DEL D proportional to the mean thrust rate R near the episode. At ``ccl_tcl``'s typical loads
    every weight is about 1 (the reward's own scales); at the lower loads of good policies the
    loads weigh more, as the score's logarithms do.
    """
    spread, rate, pitch = LOAD_TERMS
    s = float(metrics[spread.metric]) + spread.floor
    d = float(metrics[rate.metric])
    p = float(metrics[pitch.metric]) + pitch.floor
    w_rate = rate.step_scale * d / ((d + rate.floor) * max(thrust_rate_kn_s, 1e-6))
    weights = {"reward_tracking": 1.0, "reward_gate": 1.0, "reward_thrust_spread": spread.step_scale / s,
               "reward_thrust_rate": w_rate, "reward_pitch": pitch.step_scale / p}
    return np.array([weights[k] for k in TERMS])


@dataclass(frozen=True)
class SearchParams:
    """The search's settings (tuned on the validation scenarios only)."""

    base: str = "teq_tfb"
    """The base policy, a baseline's name: the search's residuals act on its demands."""
    horizon_s: float = 5.0
    """How far each candidate is rolled forward (clipped at the episode's end)."""
    replan_s: float = 1.0
    """How often a new plan is made; the chosen candidate acts in between."""
    gains_w_per_n: tuple[float, ...] = (0.0, -10.0, 10.0, 20.0, 40.0)
    """The thrust-feedback gains of the candidates (W of demand per N of thrust deviation), added to the base's
    own feedback: a negative one weakens it where it overdoes it."""
    offsets: int = 8
    """Random-shooting candidates per plan besides the gain grid: a gain of the grid and a zero-sum offset."""
    offset_std_w: float = 50e3
    """Standard deviation of the offsets' per-turbine draws (W)."""
    cem_iterations: int = 0
    """Cross-entropy refinements per plan after the first round of candidates."""
    elites: int = 4
    """Candidates kept per farm in each cross-entropy iteration."""
    objective: str = "score"
    """What a candidate's rollout is scored by: ``"reward"``, the sum of the env's reward (the primary
    score's per-step form, :func:`apc_env.scoring.step_reward`); or ``"score"``, the same terms weighted
    by the primary score's own marginal rates at the base policy's episode (:func:`score_weights`)."""
    cap_fraction: float = 0.97
    """A candidate's demand never exceeds this fraction of the turbine's available power (nor rated)
    unless the base asked for more."""
    seed: int = 0
    """Seeds the offsets' generator (one per policy, reset with the episodes)."""

    def __post_init__(self) -> None:
        for name in ("horizon_s", "replan_s"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"search: {name} must be > 0, got {getattr(self, name)}")
        if self.replan_s > self.horizon_s:
            raise ValueError(f"search: replan_s ({self.replan_s}) must not exceed horizon_s ({self.horizon_s})")
        if not self.gains_w_per_n or self.gains_w_per_n[0] != 0.0:
            raise ValueError("search: gains_w_per_n must start with 0 (the base itself is candidate 0)")
        if self.offsets < 0 or self.cem_iterations < 0 or self.elites < 1:
            raise ValueError("search: offsets and cem_iterations must be >= 0, elites >= 1")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"search: objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        if self.cem_iterations and self.elites > self.n_candidates:
            raise ValueError(f"search: elites ({self.elites}) must not exceed the candidates ({self.n_candidates})")

    @property
    def n_candidates(self) -> int:
        """Candidates rolled per farm in each round: the gain grid and the random offsets."""
        return len(self.gains_w_per_n) + self.offsets


class _Rollout:
    """One bound vector env, the batch of K replicas per farm in which its candidates roll forward, and
    (objective ``"score"``) the batch of one replica per farm that calibrates the objective."""

    def __init__(self, env: Any, k: int, calibrate: bool) -> None:
        self.env = env
        self.num = env.num_envs
        self.k = k
        self.idx = np.repeat(np.arange(self.num), k)
        self.batch = self._twin(self.idx, TERMS)
        self.calib = self._twin(np.arange(self.num), CALIBRATION_KEYS) if calibrate else None
        self.weights = np.ones((self.num, len(TERMS)))

    def _twin(self, farms: np.ndarray, info_keys: tuple[str, ...]) -> Any:
        """A vector env whose sub-env j has the bound env's settings and the base scenario of its sub-env
        ``farms[j]`` (a batch of the leaderboard's plays several scenarios: their SCADA models differ)."""
        from apc_env.envs.vector_env import WakedFarmVectorEnv

        env = self.env
        bases = [env.base_scenarios[i] for i in farms]
        return WakedFarmVectorEnv(len(farms), scenario=bases, sim=env.model.sim, version=env.version,
                                  privileged=env.obs_layout.privileged, info_keys=info_keys,
                                  autoreset_mode="disabled")

    def close(self) -> None:
        self.batch.close()
        if self.calib is not None:
            self.calib.close()


class SearchPolicy(BaselinePolicy):
    """Receding-horizon search over residuals on a base policy, by rolling the simulator forward (privileged)."""

    name = "search"
    privileged = True
    on_request = True
    """Left out of the default leaderboard (its rollouts cost many times the other baselines together);
    ``apc-bench leaderboard --policies search`` runs it."""
    params = SearchParams()

    def __init__(self, layout, params: SearchParams | None = None) -> None:
        super().__init__(layout)
        from . import make_baseline

        self.params = params or type(self).params
        self.base = make_baseline(self.params.base, layout)
        if getattr(self.base, "privileged", False) or getattr(self.base, "bind", None) is not None:
            raise ValueError(f"search: the base must be a non-privileged baseline, got {self.params.base!r}")
        dt = self.control_dt_s
        self.horizon_steps = max(1, int(round(self.params.horizon_s / dt)))
        self.replan_steps = max(1, int(round(self.params.replan_s / dt)))
        self.base_state_size = getattr(self.base, "state_size", 0)
        self.n_params = 1 + self.n_turbines  # gain, offsets
        self.state_size = self.base_state_size + self.n_params + 1  # base state, chosen candidate, steps since plan
        self._rollouts: list[_Rollout] = []
        self._rng = np.random.default_rng(self.params.seed)
        self.plans = 0
        """Plans made since :meth:`bind` (for the cost per control step)."""
        self.planned: np.ndarray | None = None
        """The objective of each farm's chosen candidate over the horizon, as the last plan rolled it."""

    # ------------------------------------------------------------------ the planner hook
    def bind(self, envs: list[Any]) -> None:
        """Take the vector envs whose sub-envs, in order, are the rows of the observations to come."""
        modes = {getattr(env, "action_mode", "demand") for env in envs}
        if modes - {"demand"}:
            raise ValueError(f"search: acts in the demand action mode (its base's and residuals' demands), "
                             f"the envs have {sorted(modes)}")
        for r in self._rollouts:
            r.close()
        calibrate = self.params.objective == "score"
        self._rollouts = [_Rollout(env, self.params.n_candidates, calibrate) for env in envs]
        self._rng = np.random.default_rng(self.params.seed)
        self.plans = 0

    def close(self) -> None:
        for r in self._rollouts:
            r.close()
        self._rollouts = []

    # ------------------------------------------------------------------ acting
    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.layout.size:
            raise ValueError(f"observation: expected a batch (B, {self.layout.size}) of the bound envs, got {obs.shape}")
        if not self._rollouts:
            raise RuntimeError("search: bind(envs) first; it rolls the envs' own simulator forward "
                               "(apc_env.evaluation.evaluate does so)")
        b = obs.shape[0]
        if b != sum(r.num for r in self._rollouts):
            raise ValueError(f"observation: {b} rows, the bound envs have {sum(r.num for r in self._rollouts)} sub-envs")
        start = np.zeros(b, bool) if episode_start is None else np.asarray(episode_start, dtype=bool).reshape(b)
        if state is None:
            state = np.zeros((b, self.state_size))
            start[:] = True
        state = np.array(state, dtype=float, copy=True).reshape(b, self.state_size)
        state[start] = 0.0
        s0, p0 = self.base_state_size, self.base_state_size + self.n_params
        base_state, plan, since = state[:, :s0], state[:, s0:p0], state[:, p0]
        due = start | (since >= self.replan_steps)
        if due.any():
            if not due.all():
                raise RuntimeError("search: the bound envs' episodes must start together (they do in evaluate)")
            if start.any() and self.params.objective == "score":
                self._calibrate(obs, base_state, start)
            plan = self._plan(obs, base_state, start)
            since = np.zeros(b)
        base_action, new_base = self.base.predict(obs, base_state if s0 else None, start, True)
        action, new_base = self._act(base_action, new_base, plan, self._exact_rows(), start)
        out = np.concatenate([np.asarray(new_base, float).reshape(b, s0), plan, (since + 1.0)[:, None]], axis=1)
        return action, out

    def _exact_rows(self) -> Any:
        """The bound envs' exact states, concatenated farm after farm."""
        return _Exact.of([r.env.state for r in self._rollouts])

    def _act(self, base_action: np.ndarray, base_state: Any, plan: np.ndarray, exact: "_Exact",
             first: np.ndarray) -> tuple[np.ndarray, Any]:
        """The plans' actions and the base's next state, told the demands applied where a residual changed them
        (:meth:`baselines.base.BaselinePolicy.record_applied`; elsewhere both are the base's own, to the bit)."""
        action, demand, active = self._apply(base_action, plan, exact)
        if demand is not None and self.base_state_size:
            base_state = self.base.record_applied(base_state, demand, active, first)
        return action, base_state

    def _apply(self, base_action: np.ndarray, plan: np.ndarray,
               exact: "_Exact") -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """The candidates' actions: the base's, plus the plan's residual on the exact state; with the demands (W,
        None where no plan has a residual) and the rows whose plan has one."""
        gain, offset = plan[:, 0], plan[:, 1:]
        active = (gain != 0.0) | np.any(offset != 0.0, axis=1)
        if not active.any():
            return base_action, None, active
        on = exact.in_service
        count = np.maximum(on.sum(axis=1, keepdims=True), 1)
        thrust = exact.thrust_n
        mean = np.where(on, thrust, 0.0).sum(axis=1, keepdims=True) / count
        residual = np.where(on, gain[:, None] * (mean - thrust) + offset, 0.0)
        base_demand = (base_action.astype(float) + 1.0) * (0.5 * self.rated_power_w)
        cap = np.maximum(base_demand, np.minimum(self.params.cap_fraction * exact.available_power_w, self.rated_power_w))
        demand = np.clip(base_demand + residual, 0.0, cap)
        action = demand_to_action(demand, self.rated_power_w).astype(np.float32)
        return np.where(active[:, None], action, base_action), demand, active

    # ------------------------------------------------------------------ planning
    def _plan(self, obs: np.ndarray, base_state: np.ndarray, start: np.ndarray) -> np.ndarray:
        """The best candidate of every farm (B, 1 + N): gain and offsets."""
        self.plans += 1
        p = self.params
        k = p.n_candidates
        b, n = obs.shape[0], self.n_turbines
        first = np.zeros((b, k, self.n_params))
        first[:, : len(p.gains_w_per_n), 0] = np.asarray(p.gains_w_per_n)[None, :]
        if p.offsets:
            first[:, len(p.gains_w_per_n):, 0] = self._rng.choice(np.asarray(p.gains_w_per_n), size=(b, p.offsets))
            first[:, len(p.gains_w_per_n):, 1:] = self._zero_sum(self._rng.normal(0.0, p.offset_std_w, (b, p.offsets, n)))
        cands = first
        returns = self._roll(obs, base_state, start, cands)
        best_c = cands[np.arange(b), np.argmax(returns, axis=1)]
        best_r = returns.max(axis=1)
        for _ in range(p.cem_iterations):
            order = np.argsort(-returns, axis=1, kind="stable")[:, : p.elites]
            elite = np.take_along_axis(cands, order[:, :, None], axis=1)
            mu, sd = elite.mean(axis=1, keepdims=True), elite.std(axis=1, keepdims=True) + 1e-9
            cands = mu + sd * self._rng.standard_normal((b, k, self.n_params))
            cands[:, 0] = best_c  # the best so far is rolled again, so it stays reachable
            cands[:, :, 0] = np.maximum(cands[:, :, 0], min(p.gains_w_per_n))
            cands[:, :, 1:] = self._zero_sum(cands[:, :, 1:])
            returns = self._roll(obs, base_state, start, cands)
            better = returns.max(axis=1) > best_r
            best_c = np.where(better[:, None], cands[np.arange(b), np.argmax(returns, axis=1)], best_c)
            best_r = np.maximum(best_r, returns.max(axis=1))
        self.planned = best_r
        return best_c

    def _zero_sum(self, offsets: np.ndarray) -> np.ndarray:
        return offsets - offsets.mean(axis=-1, keepdims=True)

    def _roll(self, obs: np.ndarray, base_state: np.ndarray, start: np.ndarray, cands: np.ndarray) -> np.ndarray:
        """(B, K) returns: each farm's K candidates rolled ``horizon_s`` forward from the bound envs' state."""
        b, k = cands.shape[:2]
        flat = cands.reshape(b * k, self.n_params)
        returns = np.zeros(b * k)
        rows = 0
        for r in self._rollouts:
            sl = slice(rows * k, (rows + r.num) * k)
            returns[sl] = self._roll_one(r, obs[rows : rows + r.num], base_state[rows : rows + r.num],
                                         start[rows : rows + r.num], flat[sl])
            rows += r.num
        return returns.reshape(b, k)

    def _roll_one(self, r: _Rollout, obs, base_state, start, flat) -> np.ndarray:
        """The objective of each of ``r``'s farms' K candidates (``flat``: (num K, 1 + N)) over the horizon."""
        env = r.env
        r.batch.load_state_dict(env.snapshot(r.idx))
        steps = min(self.horizon_steps, _remaining(env))
        o = np.repeat(obs, r.k, axis=0)
        st = np.repeat(base_state, r.k, axis=0) if self.base_state_size else None
        ep = np.repeat(start, r.k)
        weights = np.repeat(r.weights, r.k, axis=0)
        reward_only = self.params.objective == "reward"
        spread = TERMS.index("reward_thrust_spread")
        ret = np.zeros(r.num * r.k)
        for _ in range(steps):
            a, st = self.base.predict(o, st, ep, True)
            a, st = self._act(a, st, flat, _Exact.of([r.batch.state]), ep)
            ep = np.zeros_like(ep)
            o, reward, _, _, info = r.batch.step(a)
            if reward_only:
                ret += reward
            else:
                for j, key in enumerate(TERMS):
                    ret += weights[:, j] * (spread_term(r.batch.state) if j == spread else info[key])
        return ret

    def _calibrate(self, obs: np.ndarray, base_state: np.ndarray, start: np.ndarray) -> None:
        """Objective ``"score"``: each farm's weights from the base policy's own run of the rest of its episode
        (the primary score's metrics of that run, :func:`score_weights`)."""
        rows = 0
        for r in self._rollouts:
            sl = slice(rows, rows + r.num)
            rows += r.num
            env, calib = r.env, r.calib
            calib.load_state_dict(env.snapshot())
            steps = _remaining(env)
            rec = {k: [] for k in CALIBRATION_KEYS}
            o, st, ep = obs[sl], base_state[sl] if self.base_state_size else None, start[sl]
            for _ in range(steps):
                a, st = self.base.predict(o, st, ep, True)
                ep = np.zeros_like(ep)
                o, _, _, _, info = calib.step(a)
                for k in CALIBRATION_KEYS:
                    rec[k].append(np.array(info[k]))
            arr = {k: np.stack(v) for k, v in rec.items()}
            for i, sc in enumerate(env.scenarios):
                traj = Trajectory(time_s=arr["time_s"][:, i], farm_reference_w=arr["farm_reference_w"][:, i],
                                  farm_power_w=arr["farm_power_w"][:, i], thrust_n=arr["thrust_n"][:, i],
                                  saturated=arr["saturated"][:, i], power_w=arr["power_w"][:, i],
                                  control_dt_s=sc.control_dt_s, rated_power_w=self.rated_power_w,
                                  pitch_deg=arr["pitch_deg"][:, i], in_service=arr["in_service"][:, i])
                metrics = compute_metrics(traj, eval_start_s=sc.eval_start_s)
                window = arr["time_s"][:, i] >= sc.eval_start_s - 1e-9
                f = arr["thrust_n"][:, i]
                mean_rate = np.mean(np.abs(np.diff(f, axis=0)), axis=1)[window[1:]].mean() * 1e-3 / sc.control_dt_s
                r.weights[i] = score_weights(metrics, mean_rate)


def spread_term(state: Any) -> np.ndarray:
    """(B,) the reward's thrust-spread term, its spread taken over the turbines in service, as the score's metric
    takes it (``thrust_spread_kn``; the env's reward takes every turbine's thrust, a parked rotor's too, and after
    a trip it would pay the search to move the others' thrusts towards the parked one's)."""
    on, f = state.in_service, state.thrust_n
    m = np.maximum(on.sum(axis=1), 1)
    mean = np.where(on, f, 0.0).sum(axis=1) / m
    spread_kn = np.sqrt(np.where(on, (f - mean[:, None]) ** 2, 0.0).sum(axis=1) / m) * 1e-3
    return thrust_spread_term(spread_kn)


def _remaining(env: Any) -> int:
    """Control steps left in the bound env's episodes (they run in step)."""
    return int(min(sc.n_steps for sc in env.scenarios) - np.max(env.state.steps))


@dataclass(frozen=True)
class _Exact:
    """The exact per-turbine quantities a residual reads, (B, N) each."""

    thrust_n: np.ndarray
    in_service: np.ndarray
    available_power_w: np.ndarray

    @classmethod
    def of(cls, states: list[Any]) -> "_Exact":
        if len(states) == 1:
            s = states[0]
            return cls(s.thrust_n, s.in_service, s.available_power_w)
        return cls(*(np.concatenate([getattr(s, k) for s in states]) for k in ("thrust_n", "in_service", "available_power_w")))


def search_policy(**settings: Any) -> type[SearchPolicy]:
    """A :class:`SearchPolicy` subclass with other settings (for tuning scripts)."""
    params = replace(SearchParams(), **settings)
    return type("SearchPolicyTuned", (SearchPolicy,), {"params": params})
