"""From scenarios to the core's inputs: the base scenarios of a batch, its shared farm model, and each
drawn episode's conditions (wind, the direction turn, the outage)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from apc_env.core import FarmConditions, FarmModel, SimParams
from apc_env.scenario import Scenario, load_scenario

__all__ = ["farm_bases", "farm_conditions", "farm_model", "resolve"]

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
