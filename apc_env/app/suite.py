"""The scenario suite at a glance: groups, tiers and the feasibility margin of every scenario.

``apc-bench suite`` prints one row per shipped scenario. The **feasibility margin** says how
much the farm could give beyond what is asked, from the physics alone (no policy runs):

    margin = 1 - (largest set point over the evaluation window) / P_max

with P_max the largest steady farm power found by derating the first two rows of turbines
(rows along the wind, from the core's steady solver with wakes) on a grid of fractions
0.3, 0.4, ..., 1.0 of rated, every other turbine greedy: a lower bound of the true steady
maximum, since derating the front rows lets more wind through to the back. Randomised
scenarios are drawn with the seeds they are reported on (0 to 4 for the test and
reproduction groups, 10000 to 10004 for validation), and the table gives the smallest
margin over the draws. A margin near or below 0 means the reference's peaks ask for about
all the farm can give in steady state (the dynamics and the delayed wakes still let a good
controller through short peaks); tens of percent mean no turbine needs to saturate.
"""

from __future__ import annotations

import itertools

import numpy as np

from ..core import FarmModel, SimParams
from ..core.inflow import wind_frame
from ..envs.draws import farm_conditions
from ..envs.reference import ReferenceTable
from ..scenario import Scenario, list_scenarios, load_scenario

__all__ = ["REPORT_SEEDS", "feasibility_margin", "p_max_w", "suite_markdown"]

FRACTIONS = np.round(np.arange(0.3, 1.0 + 1e-9, 0.1), 2)
"""Derate fractions of the first two rows in the P_max search."""
REPORT_SEEDS = {"test": (0, 1, 2, 3, 4), "reproduction": (0, 1, 2, 3, 4), "validation": tuple(range(10000, 10005))}
"""The seeds each group is reported on (the leaderboard's and the agents' evaluation seeds)."""


def _rows_along_wind(sc: Scenario) -> np.ndarray:
    """(N,) row index of every turbine along the wind: streamwise positions binned by 1 rotor diameter."""
    stream, _ = wind_frame(sc.layout.xy_m()[None], np.array([sc.wind.wind_direction_deg]))
    order = np.round((stream[0] - stream[0].min()) / sc.layout.rotor_diameter_m).astype(int)
    return np.unique(order, return_inverse=True)[1]


def p_max_w(sc: Scenario, model: FarmModel | None = None) -> float:
    """The largest steady farm power (W) found by derating the first two rows (see the module docstring)."""
    model = model or FarmModel(SimParams(control_dt_s=sc.control_dt_s))
    rated = model.sim.turbine.rated_power_w
    row = _rows_along_wind(sc)
    cands = list(itertools.product(FRACTIONS, FRACTIONS))
    share = np.array([[c[0] if r == 0 else c[1] if r == 1 else 1.0 for r in row] for c in cands]) * rated
    steady = sc.with_overrides(fluctuation_intensity=0.0) if sc.wind.fluctuation_intensity else sc
    cond = farm_conditions([steady] * len(cands), sc.layout.xy_m())
    rngs = [np.random.default_rng(0) for _ in cands]
    state = model.reset(cond, share, rngs=rngs, duration_s=10.0)
    return float(np.max(state.power_w.sum(axis=1)))


def feasibility_margin(sc: Scenario, seeds: tuple[int, ...]) -> tuple[float, float]:
    """(smallest margin over the seeds' draws, P_max in W of the nominal scenario)."""
    model = FarmModel(SimParams(control_dt_s=sc.control_dt_s))
    rated = model.sim.turbine.rated_power_w
    margins, p_nominal = [], p_max_w(sc, model)
    for seed in seeds:
        drawn = sc.draw(np.random.default_rng(seed))
        table = ReferenceTable([drawn], sc.n_turbines * rated, sc.control_dt_s)
        table.fill(0, drawn)
        steps = np.arange(drawn.eval_start_step, drawn.n_steps + 1)[None]
        peak = float(table.at(steps).max())
        p = p_nominal if drawn.wind == sc.wind else p_max_w(drawn, model)
        margins.append(1.0 - peak / p)
    return min(margins), p_nominal


def _conditions(sc: Scenario) -> str:
    parts = []
    if sc.wind.turns or (sc.randomize and sc.randomize.direction_change_deg):
        parts.append("turn")
    if sc.outage is not None or (sc.randomize and sc.randomize.outage_turbines):
        parts.append("outage")
    if sc.measurement.setpoint_period_s or sc.measurement.scada_delay_s or sc.measurement.scada_noise:
        parts.append("SCADA")
    if sc.wind.fluctuation_intensity >= 0.05 or (sc.randomize and sc.randomize.fluctuation_intensity and
                                                 sc.randomize.fluctuation_intensity[1] >= 0.05):
        parts.append("turbulent")
    return ", ".join(parts) or "—"


def suite_markdown() -> str:
    """The suite table: every shipped scenario with its group, tier, farm, wind and feasibility margin."""
    order = {"reproduction": 0, "test": 1, "validation": 2, "train": 3}
    tiers = {"easy": 0, "ccl_saturates": 1, "tcl_saturates": 2, "field": 3, None: 4}
    scenarios = sorted((load_scenario(n) for n in list_scenarios()),
                       key=lambda s: (order.get(s.group, 9), tiers.get(s.tier, 9), s.name))
    lines = [
        "| scenario | group | tier | turbines | wind (m/s, deg, TI, fluct.) | base, amplitude | conditions | P_max (MW) | margin |",
        "|:---|:---|:---|---:|:---|:---|:---|---:|---:|",
    ]
    for sc in scenarios:
        w = sc.wind
        wind = f"{w.wind_speed_m_s:g}, {w.wind_direction_deg:g}, {w.turbulence_intensity:g}, {w.fluctuation_intensity:g}"
        if sc.randomize and sc.randomize.wind_speed_m_s:
            lo, hi = sc.randomize.wind_speed_m_s
            wind = f"{lo:g}-{hi:g} (drawn)"
        seeds = REPORT_SEEDS.get(sc.group)
        if seeds is None:
            margin, pm = "—", "—"
        else:
            m, p = feasibility_margin(sc, seeds)
            margin, pm = f"{100 * m:.0f} %", f"{p / 1e6:.1f}"
        ref = f"{sc.reference.base_fraction:g}, {sc.reference.amplitude_fraction:g}"
        lines.append(f"| `{sc.name}` | {sc.group} | {sc.tier or '—'} | {sc.n_turbines} | {wind} | {ref} | "
                     f"{_conditions(sc)} | {pm} | {margin} |")
    return "\n".join(lines)


def run_suite_report() -> None:
    """Print the suite table (``apc-bench suite``)."""
    print(suite_markdown())
    print("\nmargin: 1 - the largest set point over the evaluation window / the steady P_max (smallest over the "
          "reported seeds); see apc_env/app/suite.py")


if __name__ == "__main__":  # pragma: no cover
    run_suite_report()
