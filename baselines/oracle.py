"""The privileged reference controller (``oracle``): what a dispatch could do if it knew the simulator's state.

It is a *reference point* to show how much room there is above the paper's controller and
above the best non-learned baseline, not a proven upper bound, and it is ranked apart
from the competitors. It reads the env's privileged observation
(``WakedFarm-v1(privileged=True)``): the true rotor-effective wind of every turbine and
the state of each turbine's own torque controller. Each step it

1. splits the *next* farm set point plus a compensation-loop correction so that the
   turbines' steady thrusts are equal, on the steady thrust-power maps of the core's own
   solver at the **true** winds, each share capped at the power the true wind gives
   (what ``teq_ccl`` does with estimates), out-of-service turbines excluded; and
2. inverts each turbine's one-step response with its **true** generator-speed filter and
   rotor speed (no SCADA delay or noise): demand = share w_f(k+1) / (N w(k+1)), so that the
   delivered power is the share.
"""

from __future__ import annotations

import numpy as np

from apc_env.core import SimParams

from .base import BaselinePolicy, in_service
from .ccl import CompensationLoop
from .steady_maps import equal_thrust_split, thrust_map


class OraclePolicy(BaselinePolicy):
    """Equal steady thrust at the true winds on the next set point, with the one-step inversion."""

    name = "oracle"
    privileged = True

    def __init__(self, layout) -> None:
        super().__init__(layout)
        if not getattr(layout, "privileged", False):
            raise ValueError("oracle: needs the privileged observation (make the env with privileged=True)")
        sim = SimParams(control_dt_s=self.control_dt_s)
        self.gearbox = sim.turbine.gearbox_ratio
        self.alpha = sim.controller.speed_filter_alpha(self.control_dt_s)  # the core's law, at the control step
        self.ccl = CompensationLoop(self.n_turbines, self.control_dt_s, self.rated_power_w)
        self.map = thrust_map()
        self.state_size = 1 + self.n_turbines  # u_P, previous rotor speed

    def dispatch(self, meas, state):
        n = self.n_turbines
        speed = meas["rotor_speed_exact_rad_s"]
        prev = np.where(np.all(state[:, 1:] == 0.0, axis=1, keepdims=True), speed, state[:, 1:])
        u_p = self.ccl.update(state[:, 0], meas)
        total = meas["farm_reference_next_w"] + n * u_p
        wind = meas["wind_speed_m_s"]
        cap = self.map.largest_power_w(wind)  # the steady power at the largest thrust: greedy or rated
        share = equal_thrust_split(total, wind, cap, self.map, in_service(meas))
        gen_filt_next = meas["gen_speed_filt_rad_s"] + self.alpha * (self.gearbox * speed - meas["gen_speed_filt_rad_s"])
        speed_next = np.maximum(2.0 * speed - prev, 1e-3)
        demand = share * gen_filt_next / (self.gearbox * speed_next)
        return demand, np.concatenate([u_p[:, None], speed], axis=1)
