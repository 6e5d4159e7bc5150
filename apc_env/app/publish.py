"""The committed results sets: which leaderboard each CSV of ``docs/results/`` is, and ``--publish``.

Every committed CSV is the ``results.csv`` of one whole leaderboard, and ``apc-bench leaderboard
--publish docs/results/`` writes it there (then ``python -m apc_env.app.readme`` regenerates the
pages' tables from it). A published CSV replaces the committed one whole, so it must be a whole
set: the run's policies, scenarios and seeds must be exactly one of :data:`PUBLISHED_SETS`'
(checked before any work; anything else is refused in one line that names the sets):

================================  ==========================================  ===================================
CSV                               policies                                    scenarios, seeds
================================  ==========================================  ===================================
``leaderboard.csv``               the default (every baseline and agent       the paper's 4 and the test set, 0-4
                                  of ``apc-bench leaderboard``)
``validation.csv``                the default                                 the validation set, 10000-10004
``ceiling.csv``                   the on-request ones (``search``)            the paper's 4 and the test set, 0-4
``ceiling_validation.csv``        the on-request ones                         the validation set, 10000-10004
================================  ==========================================  ===================================

The reference (``ccl_tcl``) is in every set: the leaderboard adds it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..safeio import read_regular, write_atomic
from ..scoring import REFERENCE_POLICY
from .suite import REPORT_SEEDS

__all__ = ["PUBLISHED_SETS", "PublishedSet", "publish", "published_set"]


@dataclass(frozen=True)
class PublishedSet:
    """One committed results CSV: its file name, which policies (``"default"`` or ``"on_request"``) and which
    scenario groups (their seeds: :data:`apc_env.app.suite.REPORT_SEEDS`)."""

    csv: str
    policies: str
    groups: tuple[str, ...]


PUBLISHED_SETS: tuple[PublishedSet, ...] = (
    PublishedSet("leaderboard.csv", "default", ("reproduction", "test")),
    PublishedSet("validation.csv", "default", ("validation",)),
    PublishedSet("ceiling.csv", "on_request", ("reproduction", "test")),
    PublishedSet("ceiling_validation.csv", "on_request", ("validation",)),
)
"""The CSVs of ``docs/results/`` and the leaderboard each one is (``apc_env.app.readme`` reads them)."""


def _policies(kind: str) -> list[str]:
    """The policy specs of a set, the reference included (as the leaderboard adds it)."""
    from .leaderboard import default_policies, on_request_baselines

    chosen = default_policies() if kind == "default" else on_request_baselines()
    return chosen + ([] if REFERENCE_POLICY in chosen else [REFERENCE_POLICY])


def _scenarios(groups: tuple[str, ...]) -> list[str]:
    """The shipped scenarios of ``groups`` (:func:`apc_env.app.leaderboard.scenarios_in`)."""
    from .leaderboard import scenarios_in

    return scenarios_in(groups)


def published_set(policies: Sequence[str], scenarios: Sequence[str], seeds: Sequence[int]) -> PublishedSet:
    """The set a leaderboard of these policies, scenarios and seeds (in any order) is; ValueError (one line
    naming the sets) when it is none of them: a partial leaderboard would replace a whole committed CSV."""
    chosen = set(policies) | {REFERENCE_POLICY}
    for s in PUBLISHED_SETS:
        if (chosen == set(_policies(s.policies)) and set(scenarios) == set(_scenarios(s.groups))
                and set(seeds) == {x for g in s.groups for x in REPORT_SEEDS[g]}):
            return s
    names = ", ".join(f"{s.csv} ({s.policies.replace('_', '-')} policies on {' + '.join(s.groups)})"
                      for s in PUBLISHED_SETS)
    raise ValueError(f"--publish writes a whole committed CSV, and these policies, scenarios and seeds are none of "
                     f"them: {names}; run one of those sets (the defaults: no --policies/--scenarios/--seeds), or "
                     "leave out --publish")


def publish(results_csv: Path, folder: Path, chosen: PublishedSet) -> Path:
    """Copy a finished leaderboard's ``results.csv`` to ``folder / chosen.csv`` (whole or not at all)."""
    data = read_regular(results_csv, 64 << 20, "results.csv")
    return write_atomic(Path(folder) / chosen.csv, data)
