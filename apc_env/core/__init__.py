"""Pure-numpy physics of the farm, batched on axis 0. No Gymnasium import here."""

from .farm import FarmConditions, FarmModel, FarmState, SimParams, grid_layout

__all__ = ["FarmConditions", "FarmModel", "FarmState", "SimParams", "grid_layout"]
