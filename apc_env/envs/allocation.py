"""The allocation action (``action_mode="shares"`` and ``"shares_ccl"``) and the paper's CCL law.

Dispatch is an allocation: the farm's set point is known, the question is how to split it.
In the ``shares`` modes the action is one logit per turbine, a_i in [-1, 1] (finite values
outside are clipped: :data:`LOGIT_BOUND`), and the env turns it into power demands:

1. weights: w_i = exp(a_i) over the turbines in service (0 for the others): the softmax of
   the logits. The largest weight is at most e^2 (about 7.4) times the smallest; zero logits
   give equal weights.
2. the farm total T: the set point the next step is scored against (the observation's
   ``farm_reference_next_w``), plus, in ``shares_ccl``, N u_P, u_P the CCL integrator below.
3. water-filling (:func:`water_fill`): d_i = w_i T / sum(w) over the turbines not yet
   capped; a turbine whose share exceeds its cap c_i is held at c_i and the excess is shared
   again among the others, until no share exceeds its cap or all are capped. The caps are
   the estimated available powers the observation shows (``available_power_w``, clipped to
   [0, P_rated]). If T exceeds the sum of the caps (the estimate is low, or the farm cannot
   deliver), the rest is shared in proportion to the weights on top of the caps and each
   demand is clipped to P_rated: the turbines' own controllers deliver what the wind allows.

So the demands sum to T whenever T fits under the caps (at zero logits: the uniform split),
and no demand exceeds its cap; tracking holds by construction and the agent learns the
balancing. The compensation loop is the paper's (Gonzalez Silva et al., ECC 2021, section
III-A, eq. 10): u_P(k) = u_P(k-1) + K_I e(k) T_s, e the farm error now, K_I = 1 / (T_s N)
(:func:`ccl_update`). This module is the one owner of that law and of its anti-windup rule
(:func:`cannot_follow`): the env's ``shares_ccl`` and the baselines' ``CompensationLoop``
both call it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from apc_env.core.ufuncs import exp

__all__ = [
    "ACTION_MODES", "LOGIT_BOUND", "SATURATED_DEMAND", "cannot_follow", "ccl_gain", "ccl_update", "check_action_mode",
    "share_weights", "shares_to_demand", "water_fill",
]

ACTION_MODES: tuple[str, ...] = ("demand", "shares", "shares_ccl")
"""The env's action modes: normalised power demands (the default), softmax shares of the next set
point, and the shares of the next set point plus the CCL integrator's correction."""
LOGIT_BOUND = 1.0
"""The logits' bound: the action space is Box(-1, 1) as in the demand mode (what SB3 and SAC's tanh squashing
expect), and one unit of logit is a factor e in weight. The model-based split this range must hold is narrow:
``teq_ccl_ff``'s equal-thrust shares on the validation scenarios are within +-0.2 of uniform in logits (their
mean log-shares over the evaluation windows, 3 seeds each: front row +0.03 to +0.19, back row -0.02 to -0.16),
and a turbine at -1 among eight at +1 still keeps 15 % of its uniform share: the balancing uses a fifth of the
range, and the rest leaves room to shed load."""
SATURATED_DEMAND = 1.0 - 1e-6
"""A turbine asked for at least this fraction of rated power counts as unable to follow (:func:`cannot_follow`)."""


def check_action_mode(mode: Any, version: int) -> str:
    """``mode`` if it is an action mode the env ``version`` has (ValueError naming the problem otherwise)."""
    if not isinstance(mode, str) or mode not in ACTION_MODES:
        raise ValueError(f"action_mode: expected one of {', '.join(map(repr, ACTION_MODES))}, got {mode!r}")
    if mode != "demand" and version < 1:
        raise ValueError(f"action_mode: {mode!r} needs WakedFarm-v1 (it splits the next set point, a v1 observation)")
    return mode


def share_weights(action: np.ndarray, on: np.ndarray) -> np.ndarray:
    """(B, N) softmax weights exp(a_i) of logits (B, N) over the turbines ``on`` (0 for the others).

    Logits are clipped to [-1, 1], so the weights lie in [1/e, e] and need no shift by the largest
    (unnormalised: :func:`water_fill` divides by their sum). Zero logits give exactly 1.
    """
    return np.where(on, exp(np.minimum(np.maximum(action, -LOGIT_BOUND), LOGIT_BOUND)), 0.0)


def water_fill(total_w: np.ndarray, weights: np.ndarray, cap_w: np.ndarray) -> np.ndarray:
    """(B, N) split of farm totals (B,) in proportion to ``weights`` (B, N), each share capped at ``cap_w``.

    Turbines of weight 0 get nothing. Every pass gives the uncapped turbines their share of what
    the capped ones leave, d_i = w_i R / sum(w), and caps those above their cap; it ends when no
    share exceeds its cap (at most N + 1 passes: each other pass caps one turbine or more).
    Capping a turbine only raises the others' shares, so a turbine capped once stays capped.
    If every turbine is capped and R > 0 remains, R is shared in proportion to the weights on
    top of the caps. Negative totals count as 0.
    """
    remaining = np.maximum(np.asarray(total_w, dtype=np.float64), 0.0)
    free = weights > 0.0
    demand = np.zeros(weights.shape)
    for _ in range(weights.shape[-1] + 1):
        weight_sum = np.add.reduce(np.where(free, weights, 0.0), axis=-1)
        level = remaining / np.where(weight_sum > 0.0, weight_sum, 1.0)
        share = weights * level[:, None]
        over = free & (share > cap_w)
        if not over.any():
            break
        remaining = remaining - np.add.reduce(np.where(over, cap_w, 0.0), axis=-1)
        demand = np.where(over, cap_w, demand)
        free = free & ~over
    demand = np.where(free, share, demand)
    left = np.where(free.any(axis=-1), 0.0, np.maximum(remaining, 0.0))  # every turbine capped: the rest
    if left.any():
        weight_sum = np.add.reduce(weights, axis=-1)
        demand = demand + weights * (left / np.where(weight_sum > 0.0, weight_sum, 1.0))[:, None]
    return demand


def shares_to_demand(
    action: np.ndarray, total_w: np.ndarray, available_w: np.ndarray, on: np.ndarray, rated_power_w: float
) -> np.ndarray:
    """(B, N) power demands (W) of the ``shares`` action (B, N): the farm totals (B,) split by the
    softmax weights over the turbines ``on``, water-filled under the caps ``available_w`` clipped to
    [0, P_rated], then clipped to [0, P_rated] (see the module docstring)."""
    cap = np.minimum(np.maximum(available_w, 0.0), rated_power_w)
    demand = water_fill(total_w, share_weights(action, on), np.where(on, cap, 0.0))
    return np.minimum(demand, rated_power_w)


def ccl_gain(n_turbines: int, control_dt_s: float) -> float:
    """The CCL integrator's gain K_I = 1 / (T_s N_t): the paper's fixed gain (eq. 10), which closes
    the farm error in one step on the pure-delay turbine model P_meas(k) = P_dem(k-1) of eq. 9."""
    return 1.0 / (control_dt_s * n_turbines)


def ccl_update(
    u_p: np.ndarray, error_w: np.ndarray, all_blocked: np.ndarray, started: np.ndarray, gain: float, dt_s: float
) -> np.ndarray:
    """The CCL integrator's next value u_P(k) = u_P(k-1) + K_I e(k) T_s (B,), from the farm errors
    e = P_ref - P_meas (B,) now.

    Anti-windup: where every turbine cannot follow a raised set point (``all_blocked``, from
    :func:`cannot_follow`), the integrator may only decrease (the farm is over-producing). It
    integrates only where the grid signal has ``started`` (the paper's loops start with the AGC
    signal); elsewhere u_P is held.
    """
    step = gain * error_w * dt_s
    step = np.where(all_blocked & (step > 0), 0.0, step)
    return np.where(started, u_p + step, u_p)


def cannot_follow(saturated: np.ndarray, demand_w: np.ndarray, on: np.ndarray, rated_power_w: float) -> np.ndarray:
    """Turbines that cannot follow a raised set point: saturated, already asked for rated, or out of service.

    The paper calls a turbine saturated when P_dem > P_greedy, P_greedy being at most rated
    power. Demands are clipped to rated, so a turbine whose requested set point exceeds rated
    shows up with an applied demand at rated and no flag from its own controller; for the farm
    loops it is saturated all the same (without this the CCL's anti-windup never engages while
    the front row is held at rated power).
    """
    return saturated | (demand_w >= rated_power_w * SATURATED_DEMAND) | ~on
