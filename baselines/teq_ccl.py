"""The compensation loop with a thrust-equalising allocation (``teq_ccl``).

A model-based dispatch from the observation alone: the paper's CCL integrator (section
III-A) sets the farm command P_ref + N_t u_P, and the command is split so that the
turbines' *steady-state* thrusts are equal, read from the steady thrust-power maps of the
core's own steady solver at each turbine's estimated wind, each share capped at the
turbine's estimated available power (:func:`~baselines.steady_maps.equal_thrust_split`).
Where the paper's TCL integrates measured thrust errors towards the mean, this goes to
the balanced allocation in one step; the CCL corrects what the steady maps get wrong
(wake interaction, transients, estimator error).
"""

from __future__ import annotations

from .base import in_service
from .ccl import CCLAllocationPolicy
from .steady_maps import equal_thrust_split, thrust_map


class TeqCCLPolicy(CCLAllocationPolicy):
    """P_dem = equal-thrust split of P_ref + N_t u_P at the estimated winds, capped at available power."""

    name = "teq_ccl"

    def __init__(self, layout) -> None:
        super().__init__(layout)
        self.map = thrust_map()

    def split(self, total_w, meas):
        return equal_thrust_split(total_w, meas["wind_speed_est_m_s"], meas["available_power_w"], self.map,
                                  in_service(meas))


class TeqCCLFFPolicy(TeqCCLPolicy):
    """``teq_ccl`` splitting the next set point (causal feedforward), as ``ccl_tcl_ff`` does for ``ccl_tcl``.

    The observation holds the set point the next step's power is scored against; ``teq_ccl``
    splits the one now, so after each change of a held or fast-moving set point its farm
    power lags one step and the CCL integrator has to catch it up. Only the set point
    changes: ``ccl_tcl_ff``'s speed compensation was tried on top and scored 0.3 points
    lower on the validation scenarios (mean of the four, episode seeds 10000-10002: 141.35
    against 141.67), so it is not used.
    """

    name = "teq_ccl_ff"
    next_set_point = True
