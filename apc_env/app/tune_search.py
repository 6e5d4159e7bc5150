"""The privileged search's tuning on the validation scenarios: the settings tried, run again on request.

``python -m apc_env.app.tune_search --out DIR`` evaluates the search's base and every variant
of :data:`VARIANTS` on the four validation scenarios (seeds 10000-10004; never a test
scenario), writes each variant's rows to ``DIR/{label}.csv`` as it finishes (a rerun skips
what is there), and prints the per-tier paired difference to the base (stratified bootstrap
95 % CI) with the wall time of each. ``--variants`` picks some. The shipped settings
(:class:`baselines.search.SearchParams`'s defaults) are the variant ``shipped``; the others are
what it was chosen against (docs/ceiling.md has the table).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..evaluation import evaluate
from ..scoring import REFERENCE_POLICY
from .readme import read_results_csv
from .results import add_scores, paired_table, write_results_csv
from .specs import parse_spec

__all__ = ["VALIDATION_SCENARIOS", "VALIDATION_SEEDS", "VARIANTS", "main", "run_variant"]

VALIDATION_SCENARIOS = ("val_easy", "val_ccl_saturates", "val_tcl_saturates", "val_field")
VALIDATION_SEEDS = (10000, 10001, 10002, 10003, 10004)

_GAINS = (0.0, 20.0, 40.0, 60.0, 80.0)
_FF = {"base": "teq_ccl_ff"}
_TFB_GAINS = (0.0, -10.0, 10.0, 20.0, 40.0)
VARIANTS: dict[str, dict[str, Any]] = {
    # on teq_ccl_ff (the first base, docs/ceiling.md's first table)
    "reward_h3": {**_FF, "objective": "reward", "gains_w_per_n": (0.0, 20.0, 40.0), "horizon_s": 3.0, "offsets": 0},
    "reward_h5": {**_FF, "objective": "reward", "gains_w_per_n": _GAINS, "horizon_s": 5.0, "offsets": 0},
    "score_h3": {**_FF, "objective": "score", "gains_w_per_n": (0.0, 20.0, 40.0), "horizon_s": 3.0, "offsets": 0},
    "score_h5": {**_FF, "objective": "score", "gains_w_per_n": _GAINS, "horizon_s": 5.0, "offsets": 0},
    "score_h10": {**_FF, "objective": "score", "gains_w_per_n": (*_GAINS, 120.0), "horizon_s": 10.0, "offsets": 0},
    "ff_shipped": {**_FF, "gains_w_per_n": _GAINS, "offsets": 8},
    "ff_shipped_cem1": {**_FF, "gains_w_per_n": _GAINS, "offsets": 8, "cem_iterations": 1},
    # on teq_tfb (the shipped base)
    "tfb_gains": {"gains_w_per_n": _TFB_GAINS, "offsets": 0},
    "shipped": {},
}
"""The settings tried, by label (each overrides :class:`baselines.search.SearchParams`'s defaults)."""


def run_variant(label: str, out: Path) -> list[dict[str, Any]]:
    """The rows of one variant (or of the base, ``label`` its name, or of the reference) on the validation
    scenarios, from ``out/{label}.csv`` if it is there, else run and written there."""
    path = out / f"{label}.csv"
    if path.is_file():
        return read_results_csv(path)
    if label in VARIANTS:
        from baselines.search import search_policy

        policy: Any = search_policy(**VARIANTS[label])
        kwargs = {"privileged": True}
    else:
        policy = parse_spec(label)
        kwargs = policy.env_kwargs
    rows, t0 = [], time.perf_counter()
    for scenario in VALIDATION_SCENARIOS:
        for r in evaluate(policy, scenario, VALIDATION_SEEDS, env_kwargs=kwargs):
            rows.append({**r.to_json(), "policy": label})
    print(f"{label}: {time.perf_counter() - t0:.0f} s", flush=True)
    write_results_csv(rows, path)
    return rows


def main(argv: list[str] | None = None) -> None:
    from baselines.search import SearchParams

    parser = argparse.ArgumentParser(prog="python -m apc_env.app.tune_search", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, type=Path, help="folder for the variants' rows (reused)")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    bases = {label: replace(SearchParams(), **VARIANTS[label]).base for label in args.variants}
    rows = run_variant(REFERENCE_POLICY, args.out)
    for base in dict.fromkeys(bases.values()):
        rows += run_variant(base, args.out)
    for label in args.variants:
        rows += run_variant(label, args.out)
    add_scores(rows)
    print("\npaired with each variant's base on the validation scenarios, mean [95 % CI]:")
    for base in dict.fromkeys(bases.values()):
        table = paired_table(rows, "validation", reference=base)
        for label in (v for v in args.variants if bases[v] == base):
            cells = "  ".join(f"{tier} {v[0]:+.1f} [{v[1]:+.1f}, {v[2]:+.1f}]" for tier, v in table[label].items())
            print(f"  {label:16s} - {base}: {cells}")


if __name__ == "__main__":  # pragma: no cover
    main()
