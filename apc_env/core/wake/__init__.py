"""Dynamic wake: the velocity-deficit models, added turbulence, superposition and geometry.

One model per file, chosen by :attr:`WakeParams.velocity_model` through :data:`WAKE_MODELS`
(as FLORIS v4's model map in ``core/wake.py``):

- ``"gauss"`` (:mod:`.gauss`): Bastankhah and Porte-Agel (2014), FLORIS v4 defaults;
- ``"jensen"`` (:mod:`.jensen`): Jensen's top hat, FLORIS v4's ``jensen`` (k = 0.05).

Every model has the same small protocol, generic over numpy arrays and numba scalars:
``constants(params)``, ``pair_terms(constants, ct, ti, dx, D) -> (amplitude, shape)``,
``point_deficit(amplitude, shape, r2)`` and ``lateral_cutoff_m(constants, dx, ti0, D)``.
The compiled wake tick reaches every model through the one dispatch here (:func:`farm_cutoff_terms`,
:func:`pair_cutoff_m`, :func:`pair_terms`, :func:`deficit`: a branch per model on its ``kernel_id``, its
position in :data:`MODELS`), with every model's constants in one :class:`ModelConstants`. So a new model
is its own file plus its entry in :data:`MODELS`, :class:`ModelConstants` and the four branches here
(and its coefficients in :class:`WakeParams`): :mod:`apc_env.core.wake_kernels` does not change.

Shared by all models: Crespo-Hernandez added turbulence (:mod:`.turbulence`), sum-of-squares
superposition on the rotor points (:mod:`.superposition`) and the pair geometry with its
advection delays (:mod:`.geometry`). Deficits are *relative* to the ambient speed; the farm
core owns the time delays that make the wake dynamic.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import numpy as np
from numba import njit

from . import gauss, jensen
from .gauss import GaussConstants
from .geometry import rotor_points
from .jensen import JensenConstants
from .turbulence import added_turbulence

MODELS = (gauss, jensen)
"""The velocity-deficit models, one module each; a model's ``kernel_id`` is its position here."""


class WakeModel(NamedTuple):
    """One velocity-deficit model: its module's protocol functions and its kernel branch."""

    name: str
    constants: Callable[[Any], tuple]
    pair_terms: Callable
    point_deficit: Callable
    lateral_cutoff_m: Callable
    kernel_id: int


WAKE_MODELS: dict[str, WakeModel] = {
    m.__name__.rsplit(".", 1)[-1]: WakeModel(
        m.__name__.rsplit(".", 1)[-1], m.constants, m.pair_terms, m.point_deficit, m.lateral_cutoff_m, kid
    )
    for kid, m in enumerate(MODELS)
}


class ModelConstants(NamedTuple):
    """Every model's constants (one field per entry of :data:`MODELS`): what the compiled dispatch reads."""

    gauss: GaussConstants
    jensen: JensenConstants


def model_constants(p: "WakeParams") -> ModelConstants:
    """:class:`ModelConstants` of :class:`WakeParams`."""
    return ModelConstants(*(m.constants(p) for m in MODELS))


# ---------------------------------------------------------------------- the compiled dispatch
@njit(cache=True, inline="always")
def farm_cutoff_terms(model_id, mc, ambient_ti, diameter_m):  # pragma: no cover - compiled
    """The per-farm part of a model's lateral cut-off, computed once per farm (gauss: x0_min and growth)."""
    if model_id == 0:
        return gauss.cutoff_terms(mc.gauss, ambient_ti, diameter_m)
    return 0.0, 0.0


@njit(cache=True, inline="always")
def pair_cutoff_m(model_id, mc, dx_m, ambient_ti, terms, diameter_m):  # pragma: no cover - compiled
    """The model's ``lateral_cutoff_m`` of a pair at ``dx_m``, from the farm's :func:`farm_cutoff_terms`."""
    if model_id == 0:
        return gauss.cutoff_from_terms(mc.gauss, dx_m, terms[0], terms[1], diameter_m)
    return jensen.lateral_cutoff_m(mc.jensen, dx_m, ambient_ti, diameter_m)


@njit(cache=True, inline="always")
def pair_terms(model_id, mc, ct, ti, dx_m, diameter_m):  # pragma: no cover - compiled
    """The model's ``pair_terms``: (amplitude, shape) of one pair's deficit."""
    if model_id == 0:
        return gauss.pair_terms(mc.gauss, ct, ti, dx_m, diameter_m)
    return jensen.pair_terms(mc.jensen, ct, ti, dx_m, diameter_m)


@njit(cache=True, inline="always")
def deficit(model_id, amplitude, shape, r2_m2):  # pragma: no cover - compiled
    """The model's ``point_deficit``: the relative deficit of one pair at squared distance ``r2_m2``."""
    if model_id == 0:
        return gauss.point_deficit(amplitude, shape, r2_m2)
    return jensen.point_deficit(amplitude, shape, r2_m2)


@dataclass(frozen=True)
class WakeParams:
    """Wake model choice and coefficients, added turbulence, rotor averaging and advection."""

    velocity_model: str = "gauss"  # a key of WAKE_MODELS
    alpha: float = 0.58  # gauss
    beta: float = 0.077  # gauss
    ka: float = 0.38  # gauss
    kb: float = 0.004  # gauss
    jensen_we: float = 0.05  # jensen: wake decay constant (FLORIS's ``we``)
    ti_initial: float = 0.1
    ti_constant: float = 0.5
    ti_ai: float = 0.8
    ti_downstream: float = -0.32
    overlap_threshold_m_s: float = 0.05  # FLORIS: a rotor point is "in the wake" above this deficit
    rotor_grid: str = "floris"  # "floris": FLORIS's 3 x 3 TurbineGrid; "disk": equal-area rings
    rotor_rings: int = 2  # for "disk"
    rotor_points_per_ring: int = 6  # for "disk"
    lateral_cutoff_sigmas: float = 4.0  # pairs farther apart laterally are dropped (deficit < 1e-3)
    cutoff_added_turbulence: float = 0.15  # bound on Crespo-Hernandez added TI, for that cut-off only
    advection_factor: float = 1.0  # wake advection speed as a fraction of the ambient mean speed
    # Wake-generated turbulence seen by a downstream rotor: a seeded Kaimal series per rotor
    # whose std is gain * U * TI_added (TI_added = sqrt(TI^2 - TI0^2) from Crespo-Hernandez);
    # gain is the rotor-effective share of that point turbulence (rotor averaging removes
    # the rest). 0 switches it off. See the README, "Where the simulator departs from LES".
    wake_turbulence_gain: float = 0.5
    wake_turbulence_length_m: float = 340.2  # Kaimal length scale, IEC 61400-1 at hub > 60 m

    def __post_init__(self) -> None:
        if self.velocity_model not in WAKE_MODELS:
            raise ValueError(f"velocity_model: must be one of {sorted(WAKE_MODELS)}, got {self.velocity_model!r}")
        if not (0.0 <= self.wake_turbulence_gain <= 2.0):
            raise ValueError(f"wake_turbulence_gain: must lie in [0, 2], got {self.wake_turbulence_gain}")
        if self.rotor_grid not in ("floris", "disk"):
            raise ValueError(f"rotor_grid: must be 'floris' or 'disk', got {self.rotor_grid!r}")
        if not (np.isfinite(self.advection_factor) and self.advection_factor > 0):
            raise ValueError(f"advection_factor: must be positive, got {self.advection_factor}")

    @property
    def model(self) -> WakeModel:
        return WAKE_MODELS[self.velocity_model]


__all__ = ["MODELS", "WAKE_MODELS", "ModelConstants", "WakeModel", "WakeParams", "added_turbulence", "deficit",
           "farm_cutoff_terms", "model_constants", "pair_cutoff_m", "pair_terms", "rotor_points"]
