"""The paper's CCL + TCL with causal feedforward and speed compensation (``ccl_tcl_ff``).

Two things separate the paper's controller from the tracking floor, and both are known to
a farm controller without any model of the wind:

1. **The next set point.** The env's observation holds the reference the next step's power
   is scored against (``farm_reference_next_w``); the paper's law uses the reference now.
   Here the uniform share and the thrust loop's set points are computed on the next one.
2. **The turbine's one-step response.** A turbine in forced tracking commands the torque
   P_dem / (w_f eta), with w_f its *low-passed* generator speed, and then delivers
   T N w eta: the power is P_dem w / (w_f / N), not P_dem. The filter (first order at
   1.5708 rad/s, ``ControllerParams.speed_filter_corner_rad_s``) is rebuilt from the
   observed rotor speed exactly as the turbine runs it, the rotor speed one step ahead is
   extrapolated linearly, and each demand is scaled by w_f(k+1) / (N w(k+1)) so that the
   delivered power is the intended one.

The compensation and thrust loops are the paper's (eqs. 6-12), unchanged.
"""

from __future__ import annotations

import numpy as np

from apc_env.core import SimParams

from .base import in_service, uniform_share
from .ccl_tcl import CCLTCLPolicy


class CCLTCLFFPolicy(CCLTCLPolicy):
    """``ccl_tcl`` on the next set point, each demand divided by the predicted power-to-demand ratio."""

    name = "ccl_tcl_ff"

    def __init__(self, layout) -> None:
        super().__init__(layout)
        sim = SimParams(control_dt_s=self.control_dt_s)
        self.gearbox = sim.turbine.gearbox_ratio
        self.alpha = sim.controller.speed_filter_alpha(self.control_dt_s)  # the core's law, at the control step
        n = self.n_turbines
        self.loops_size = 1 + n
        self.state_size = 1 + 3 * n  # u_P, e_I, rebuilt filter w_f, previous rotor speed

    def dispatch(self, meas, state):
        n = self.n_turbines
        loops = state[:, : self.loops_size]
        gen_filt, prev_speed = state[:, 1 + n : 1 + 2 * n], state[:, 1 + 2 * n :]
        speed = meas["rotor_speed_rad_s"]
        fresh = np.all(gen_filt == 0.0, axis=1, keepdims=True)  # episode start: the farm is at steady state
        gen_filt = np.where(fresh, self.gearbox * speed, gen_filt)
        prev_speed = np.where(fresh, speed, prev_speed)
        nxt = dict(meas, farm_reference_w=meas.get("farm_reference_next_w", meas["farm_reference_w"]))
        u_p = self.ccl.update(loops[:, 0], meas)
        e_i = self.tcl.update(loops[:, 1:], meas)
        on = in_service(meas)
        target = uniform_share(nxt["farm_reference_w"], meas) + np.where(on, u_p[:, None] + self.tcl.gain * e_i, 0.0)
        gen_filt_next = gen_filt + self.alpha * (self.gearbox * speed - gen_filt)
        speed_next = np.maximum(2.0 * speed - prev_speed, 1e-3)
        demand = target * gen_filt_next / (self.gearbox * speed_next)
        return demand, np.concatenate([u_p[:, None], e_i, gen_filt_next, speed], axis=1)
