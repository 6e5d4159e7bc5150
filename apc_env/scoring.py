"""The primary score of the benchmark, and its per-step form (the env's default reward).

The question the benchmark asks: does a dispatch policy beat the paper's controller
(``ccl_tcl``) on structural loads while tracking the grid's reference as grid practice
demands? Tracking is therefore a *constraint* and the loads are the *objective*:

1. **The tracking gate** (stated before anything was measured). Every 60 s moving mean of
   the farm error P_ref - P must stay within 2 % of the farm's rated power P_n over the
   evaluation window: Energinet's Technical Regulation 3.2.5 for wind power plants above
   11 kW (v4.1, 2010), section 5.1, "the accuracy of a completed control operation over a
   period of 1 minute may not deviate by more than 2 % of Pn". A run that fails the gate
   scores at most 0, so it can never beat a run that passes, whatever its loads. (PJM's
   qualifying performance score of 0.75 is reported but is not the gate: uniform open-loop
   dispatch passes it even where its turbines saturate.)
2. **The loads**, each relative to ``ccl_tcl`` on the same scenario and the same seeds:
   the thrust spread (the paper's balance criterion, weight 1/2), the thrust
   damage-equivalent load (rainflow, Woehler exponent 4, residue counted as half cycles as
   ASTM E1049 does, weight 1/4) and the pitch travel (actuator wear, weight 1/4).
3. **Tracking keeps counting inside the gate** at a stated exchange rate: one score point
   per 0.01 % of P_n of mean absolute tracking error above the reference's (4.5 kW on the
   paper's 45 MW farm), so that trading tracking for loads is never free.

    score = 100 - 100 * sum_k w_k [ln(L_k + f_k) - A_k] - 100 * (MAE - A_MAE) / 1 %
    score = min(score, 0)  if the run fails the tracking gate

with MAE in % of P_n, small floors f_k (1 kN, 1 kN, 0.01 deg/s) that keep a term at 0
where neither run has it (one turbine: no spread; below rated: no pitch action), and the
**anchor** A: the mean over the reference's runs on the same scenario and seeds of
ln(L_k + f_k) and of its MAE (:class:`Anchor`). So ``ccl_tcl``'s mean score over the seeds
of a table is exactly 100, lower loads score higher (20 % less thrust spread is +11 points),
and a score reads as "percent better than the paper's controller, in log-load units".
The anchor is the reference's mean over the seeds, not its run on the same seed: ``ccl_tcl``
is the noisiest controller of the table (its thrust spread varies by 11 % across
turbulence seeds where the other baselines' varies by 2 %), and pairing every episode with
it would put its noise into every policy's score.

The env's default reward (``apc_env/WakedFarm-v1``) is this score's per-step form: the
load terms are replaced by per-step quantities with the same weights over fixed scales
(:data:`LOAD_TERMS`), the tracking term is |e| in % of P_n, and a hinge charges errors
beyond the gate's 2 % (:func:`step_reward`). Its episode return ranks the baselines as the
score does (tested).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from apc_env.core import records, sums
from apc_env.core.numba_cache import invalidate_stale_cache
from apc_env.core.records import as_record, unpack
from apc_env.core.sums import farm_sum, pairwise_sum

invalidate_stale_cache(__file__, [Path(records.__file__), Path(sums.__file__)], "apc_scoring")  # inlined here

__all__ = [
    "local_thrust_penalty",
    "GATE_LIMIT_PCT",
    "GATE_METRIC",
    "LOAD_TERMS",
    "REFERENCE_POLICY",
    "REWARD_TERMS",
    "SCORE_VERSION",
    "TRACKING_METRIC",
    "Anchor",
    "LoadTerm",
    "add_scores",
    "RewardWeights",
    "farm_step_reward",
    "passes_gate",
    "reward_weights",
    "score",
    "step_reward",
    "thrust_spread_term",
]

SCORE_VERSION = "score-v1"
"""Recorded with every result: scores of different versions are never compared."""

REFERENCE_POLICY = "ccl_tcl"
"""The anchor: the paper's controller scores 100 on every episode that passes the gate."""

GATE_METRIC = "tracking_1min_max_pct"
GATE_LIMIT_PCT = 2.0
"""Energinet TR 3.2.5 section 5.1: 1-minute accuracy within 2 % of P_n."""

TRACKING_METRIC = "tracking_mae_pct"
POINTS_PER_PCT = 100.0
"""Score points per 1 % of P_n of mean absolute tracking error (one point per 0.01 %)."""


@dataclass(frozen=True)
class LoadTerm:
    """One load term: its metric, weight and floor, and the per-step quantity of the reward.

    ``step_scale`` is a typical size of the per-step quantity for ``ccl_tcl`` (measured on
    the training scenarios), so that each term enters the reward with its score weight.
    """

    metric: str
    weight: float
    floor: float
    step_quantity: str
    step_scale: float


LOAD_TERMS: tuple[LoadTerm, ...] = (
    LoadTerm("thrust_spread_kn", 0.5, 1.0, "thrust std over turbines, kN", 20.0),
    LoadTerm("thrust_del_kn", 0.25, 1.0, "mean |dF/dt| over turbines, kN/s", 10.0),
    LoadTerm("pitch_travel_deg_s", 0.25, 0.01, "mean |d theta/dt| over turbines, deg/s", 0.1),
)

GATE_REWARD_PER_PCT = 20.0
"""Reward hinge per % of P_n of error beyond the gate's 2 %: a minute spent at 2.5 % costs
about what failing the gate costs in score points (100 points over a 700 s window)."""


def passes_gate(metrics: Mapping[str, Any]) -> bool:
    """Whether a run's worst 1-minute mean error is within the gate."""
    return float(metrics[GATE_METRIC]) <= GATE_LIMIT_PCT


@dataclass(frozen=True)
class Anchor:
    """The reference policy's level on one scenario: mean log load terms and mean MAE over its runs."""

    log_loads: tuple[float, ...]
    tracking_mae_pct: float
    n_runs: int

    @classmethod
    def from_runs(cls, reference: Sequence[Mapping[str, Any]]) -> Anchor:
        """The anchor of the reference's metric dicts (its runs on the scenario's seeds)."""
        if not reference:
            raise ValueError("anchor: the reference policy has no run on this scenario")
        logs = tuple(float(np.mean([math.log(float(m[t.metric]) + t.floor) for m in reference])) for t in LOAD_TERMS)
        mae = float(np.mean([float(m[TRACKING_METRIC]) for m in reference]))
        return cls(logs, mae, len(reference))


def score(metrics: Mapping[str, Any], anchor: Anchor | Mapping[str, Any]) -> float:
    """The primary score of one run against the reference's anchor on the same scenario and seeds.

    ``metrics`` is a metric dict of :func:`apc_env.metrics.compute_metrics`; ``anchor`` an
    :class:`Anchor`, or one reference run's metric dict (the anchor of that run alone).
    """
    if not isinstance(anchor, Anchor):
        anchor = Anchor.from_runs([anchor])
    cost = 0.0
    for term, a in zip(LOAD_TERMS, anchor.log_loads):
        cost += term.weight * (math.log(float(metrics[term.metric]) + term.floor) - a)
    tracking = float(metrics[TRACKING_METRIC]) - anchor.tracking_mae_pct
    value = 100.0 - 100.0 * cost - POINTS_PER_PCT * tracking
    return min(value, 0.0) if not passes_gate(metrics) else value


def add_scores(rows: Iterable[dict[str, Any]], reference: str = REFERENCE_POLICY,
               reference_rows: Iterable[Mapping[str, Any]] | None = None) -> list[dict[str, Any]]:
    """Every row (a run's metrics with its ``scenario`` and ``policy``) with its ``score`` against the reference's
    anchor on its scenario: the one scoring path (the leaderboard's tables, ``evaluate(reference=...)``, Ray).

    The anchor of a scenario is that of the reference's runs on it (:meth:`Anchor.from_runs`): the rows
    of ``reference_rows`` if given (the reference run apart, on the same seeds), else the rows of the
    policy named ``reference`` among ``rows`` (a table's own seeds). A row of a scenario where the
    reference did not run gets ``score`` None.
    """
    rows = list(rows)
    pool = [r for r in rows if r["policy"] == reference] if reference_rows is None else list(reference_rows)
    runs: dict[str, list[Mapping[str, Any]]] = {}
    for r in pool:
        runs.setdefault(r["scenario"], []).append(r)
    anchors = {sc: Anchor.from_runs(ref) for sc, ref in runs.items()}
    for r in rows:
        anchor = anchors.get(r["scenario"])
        r["score"] = None if anchor is None else score(r, anchor)
    return rows


_SPREAD_COEF = -(LOAD_TERMS[0].weight / LOAD_TERMS[0].step_scale)
_RATE_COEF = -(LOAD_TERMS[1].weight / LOAD_TERMS[1].step_scale)
_PITCH_COEF = -(LOAD_TERMS[2].weight / LOAD_TERMS[2].step_scale)


def thrust_spread_term(spread_kn: np.ndarray) -> np.ndarray:
    """The reward's thrust-spread term of a per-step spread (kN): the score's spread weight over its typical
    ``ccl_tcl`` size (:data:`LOAD_TERMS`); :func:`step_reward` takes the spread over every turbine, a planner
    may take it over those in service, as the score's metric does."""
    return _SPREAD_COEF * spread_kn


REWARD_TERMS: tuple[str, ...] = (
    "reward_tracking", "reward_gate", "reward_thrust_spread", "reward_thrust_rate", "reward_pitch",
)
"""The per-step reward's terms, in the order :func:`farm_step_reward` writes them (the v1 env's ``info`` keys)."""


class RewardWeights(NamedTuple):
    """The per-step reward's constants for one farm size and control step (:func:`reward_weights`)."""

    err_pct_per_w: float  # 100 / (N P_rated)
    gate_coef: float  # reward per % of P_n beyond the gate
    gate_limit_pct: float
    spread_coef: float  # reward per kN of thrust spread
    rate_coef: float  # per kN/s of mean |dF/dt|
    pitch_coef: float  # per deg/s of mean |d theta/dt|
    kn_per_n_per_s: float  # 1e-3 / dt
    per_s: float  # 1 / dt


def reward_weights(farm_rated_w: float, dt_s: float) -> RewardWeights:
    """The constants of :func:`farm_step_reward` for a farm of ``farm_rated_w`` (W) stepped every ``dt_s``."""
    return RewardWeights(100.0 / farm_rated_w, -GATE_REWARD_PER_PCT, GATE_LIMIT_PCT, _SPREAD_COEF, _RATE_COEF,
                         _PITCH_COEF, 1e-3 / dt_s, 1.0 / dt_s)


@njit(cache=True, inline="always")
def _row_sum(a, n, any_size):  # pragma: no cover - compiled
    """numpy's sum of ``a[:n]``: one inlined leaf (n <= 128) unless ``any_size`` is given (the branch is
    pruned at compile time, so the leaf-only form carries no call to the general sum)."""
    if any_size is None:
        return farm_sum(a, n)
    return 0.0 + pairwise_sum(a, 0, n)


@njit(cache=True, inline="always")
def farm_step_reward(w, b, error_w, thrust, prev_thrust, pitch, prev_pitch, pitch_scale, work, terms,
                     any_size=None):  # pragma: no cover - compiled
    """Farm b's per-step reward: its terms into ``terms[:, b]`` (:data:`REWARD_TERMS`), their sum returned.

    The one implementation of the reward (the env's compiled step inlines it, :func:`step_reward` loops
    it over a batch). ``w``: the :class:`RewardWeights`; ``error_w``: the farm error P_ref - P (W);
    ``thrust`` (N,) and ``pitch`` (N,): the farm's rows now, ``prev_thrust[b]`` and ``prev_pitch[b]`` the
    step before, pitch in degrees once times ``pitch_scale``; ``work`` three (N,) scratch rows, one per
    sum over turbines (with one row shared by the three, the env's ``after_step`` kernel took 111-140 us
    over 1024 farms of 9, with a row each 74-75 us: the same bits, the two commits alternated).
    numpy's pairwise sums (:mod:`apc_env.core.sums`): farms of at most 128 turbines unless
    ``any_size`` is given.
    """
    n = thrust.size
    err_pct = abs(error_w) * w.err_pct_per_w
    sq, rate, pitch_step = work
    for i in range(n):
        rate[i] = abs(thrust[i] - prev_thrust[b, i])
        pitch_step[i] = abs(pitch[i] * pitch_scale - prev_pitch[b, i] * pitch_scale)
    mean = _row_sum(thrust, n, any_size) / n
    for i in range(n):
        d = thrust[i] - mean
        sq[i] = d * d
    spread_kn = np.sqrt(_row_sum(sq, n, any_size) / n) * 1e-3
    rate_kn_s = _row_sum(rate, n, any_size) / n * w.kn_per_n_per_s
    pitch_rate = _row_sum(pitch_step, n, any_size) / n * w.per_s
    over = err_pct - w.gate_limit_pct
    t_track = -err_pct
    t_gate = w.gate_coef * (over if over >= 0.0 else 0.0)
    t_spread = w.spread_coef * spread_kn
    t_rate = w.rate_coef * rate_kn_s
    t_pitch = w.pitch_coef * pitch_rate
    terms[0, b], terms[1, b], terms[2, b], terms[3, b], terms[4, b] = t_track, t_gate, t_spread, t_rate, t_pitch
    return ((((0.0 + t_track) + t_gate) + t_spread) + t_rate) + t_pitch


@njit(cache=True)
def _batch_step_reward(weights, error_w, thrust, prev_thrust, pitch, prev_pitch, terms, reward):  # pragma: no cover
    w = unpack(weights[0])
    n = thrust.shape[1]
    row_thrust, row_pitch = np.empty(n), np.empty(n)
    work = (np.empty(n), np.empty(n), np.empty(n))
    for b in range(thrust.shape[0]):
        for i in range(n):
            row_thrust[i] = thrust[b, i]
            row_pitch[i] = pitch[b, i]
        reward[b] = farm_step_reward(w, b, error_w[b], row_thrust, prev_thrust, row_pitch, prev_pitch, 1.0, work, terms,
                                     True)


def step_reward(
    error_w: np.ndarray,
    farm_rated_w: float,
    thrust_n: np.ndarray,
    prev_thrust_n: np.ndarray,
    pitch_deg: np.ndarray,
    prev_pitch_deg: np.ndarray,
    dt_s: float,
) -> dict[str, np.ndarray]:
    """The per-step reward terms of a batch (B,) from the farm error and the (B, N) thrust and pitch.

    Returns ``reward_tracking``, ``reward_gate``, ``reward_thrust_spread``,
    ``reward_thrust_rate``, ``reward_pitch`` (each (B,), all <= 0) and their sum ``reward``: the
    terms of :func:`farm_step_reward`, farm by farm.
    """
    def rows(x: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(x, dtype=np.float64)

    thrust = rows(thrust_n)
    terms = np.empty((len(REWARD_TERMS), thrust.shape[0]))
    reward = np.empty(thrust.shape[0])
    _batch_step_reward(as_record(reward_weights(farm_rated_w, dt_s)), rows(error_w), thrust, rows(prev_thrust_n),
                       rows(pitch_deg), rows(prev_pitch_deg), terms, reward)
    return {**dict(zip(REWARD_TERMS, terms)), "reward": reward}


def local_thrust_penalty(thrust_n: np.ndarray, weight: float) -> np.ndarray:
    """Each turbine's share of a multi-agent reward shaping, ``weight * ((F_i - mean F) / 1 MN)^2``.

    ``thrust_n`` is (N,) or (B, N); the mean is over the last (turbine) axis. The one owner of
    the formula for the PettingZoo env (``local_thrust_weight``) and the batched multi-agent
    training adapter; not part of the primary score.
    """
    f = np.asarray(thrust_n, dtype=float)
    dev = (f - f.mean(axis=-1, keepdims=True)) * 1e-6
    return weight * dev * dev
