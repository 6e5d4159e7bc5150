"""The jobs of the leaderboard's backends, as results JSONs.

The process pool (:mod:`apc_env.app.leaderboard`) runs :func:`evaluate_group_job`: policies that
act in the same env on every scenario of a farm layout and episode length, all their farms as
one batch of one env (one call of each policy per control step, on its own rows). The Ray tasks (:mod:`apc_env.app.ray_backend`) run
:func:`evaluate_job`, one (policy, scenario) pair. A baseline's run gives the same bits whichever
job computed it: each farm of a batch runs as in a batch of its scenario alone. A trained
network's actions can differ in the last bits with the size of the batch around them (torch's
matrix kernels block the rows): 2 of 10 runs of the shipped PPO agents, up to 4.9e-6 relative in a
metric, as much as the same code differs between CPUs (7.8e-6 against the committed results).
"""

from __future__ import annotations

from typing import Any

from ..evaluation import evaluate, evaluate_policies_together
from ..scenario import Scenario
from .specs import PolicySpec, parse_spec

__all__ = ["evaluate_group_job", "evaluate_job"]


def evaluate_job(policy: str | PolicySpec, scenario: str | Scenario, seeds: tuple[int, ...]) -> list[dict[str, Any]]:
    """One (policy, scenario) pair, all seeds batched; the results JSON of each run (scored later, paired)."""
    return [r.to_json() for r in evaluate(parse_spec(policy), scenario, seeds)]


def evaluate_group_job(policies: tuple[str | PolicySpec, ...], scenarios: tuple[str | Scenario, ...],
                       seeds: tuple[int, ...]) -> list[dict[str, Any]]:
    """Policies that act in the same env on scenarios of one farm layout and episode length, every (policy,
    scenario, seed) in one batch (:func:`apc_env.evaluation.evaluate_policies_together`); the results
    JSON of each run, policy after policy and scenario after scenario (scored later, paired)."""
    runs = evaluate_policies_together([parse_spec(p) for p in policies], list(scenarios), seeds)
    return [r.to_json() for per_policy in runs for per_scenario in per_policy for r in per_scenario]
