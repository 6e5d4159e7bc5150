"""The one policy interface that baselines and trained agents share.

It is stable-baselines3's ``predict(obs, state, episode_start, deterministic)`` (SB3
``common/type_aliases.py`` ``PolicyPredictor``): the evaluation path, the leaderboard and the
CLI only ever call ``predict``, so a heuristic controller and a trained network are compared
on exactly the same footing. Baselines act from the observation alone, decoded to SI units
with the env's :class:`~apc_env.envs.observation.ObservationLayout`; their controller memory
(integrators) travels in ``state``, as an RNN's hidden state would.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from apc_env.core import SimParams
from apc_env.envs import allocation
from apc_env.envs.observation import ObservationLayout, demand_to_action

RATED_POWER_W = SimParams().turbine.rated_power_w
"""The default turbine's rated power (owned by ``apc_env.core.TurbineParams``)."""


class Policy(Protocol):
    """Anything with SB3's ``predict``: baselines, SB3 models, loaded agents."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]: ...


class BaselinePolicy:
    """A farm controller acting on decoded observations; subclasses implement :meth:`dispatch`.

    ``predict`` takes one observation ``(D,)`` or a batch ``(B, D)`` and returns actions of
    the matching shape. ``state`` is a float array ``(B, state_size)``; it is reset to
    zeros where ``episode_start`` is true (and when ``state`` is None).
    """

    name = "baseline"
    state_size = 0
    privileged = False
    """True for a controller that reads the simulator's internal state (ranked apart)."""

    def __init__(self, layout: ObservationLayout) -> None:
        self.layout = layout
        self.n_turbines = layout.n_turbines
        self.control_dt_s = layout.control_dt_s
        self.rated_power_w = layout.rated_power_w

    def predict(
        self,
        observation: np.ndarray,
        state: np.ndarray | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        obs = np.asarray(observation, dtype=float)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[1] != self.layout.size:
            raise ValueError(f"observation: expected shape ({self.layout.size},) or (B, {self.layout.size}), got {obs.shape}")
        b = batch.shape[0]
        if state is None:
            state = np.zeros((b, self.state_size))
        else:
            state = np.array(state, dtype=float, copy=True).reshape(b, self.state_size)
        if episode_start is not None:
            start = np.asarray(episode_start, dtype=bool).reshape(b)
            state[start] = 0.0
        demand, state = self.dispatch(self.layout.decode(batch), state)
        action = demand_to_action(demand, self.rated_power_w).astype(np.float32)
        return (action[0], state) if single else (action, state)

    def dispatch(self, meas: dict[str, np.ndarray], state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Power demands (B, N) in W from decoded measurements, and the next state."""
        raise NotImplementedError

    def record_applied(self, state: np.ndarray, applied_w: np.ndarray, rows: np.ndarray,
                       first: np.ndarray) -> np.ndarray:
        """The state after this step's demands were replaced, in ``rows`` (B,) bool, by ``applied_w`` (B, N), W.

        A wrapper that changes a policy's demands before the env applies them (the privileged
        search adds residuals) tells the policy what was applied, as an actuator's
        back-calculation would: a policy whose state models its own applied demands (the torque
        rate limit's power model, the SCADA echo) then keeps modelling the turbines as they are.
        ``first`` (B,) marks the rows at their episode's first step. The other rows are left as
        they are, to the bit. A policy whose state does not hold its demands returns ``state``.
        """
        return state


def in_service(meas: dict[str, np.ndarray]) -> np.ndarray:
    """(B, N) turbines in service: the observation's flag (v1), every turbine otherwise.

    A real farm controller is told when a turbine goes out of service; every baseline gives
    an out-of-service turbine no demand and shares the farm's set point among the others.
    """
    flags = meas.get("in_service")
    return np.ones(meas["power_w"].shape, dtype=bool) if flags is None else flags


def uniform_share(total_w: np.ndarray, meas: dict[str, np.ndarray]) -> np.ndarray:
    """(B, N): the farm totals (B,) split evenly over the turbines in service (0 for the others)."""
    on = in_service(meas)
    return np.where(on, (total_w / np.maximum(on.sum(axis=1), 1))[:, None], 0.0)


def cannot_follow(meas: dict[str, np.ndarray], rated_power_w: float) -> np.ndarray:
    """Turbines that cannot follow a raised set point: saturated, already asked for rated, or out of service.

    The rule is :func:`apc_env.envs.allocation.cannot_follow` (its one owner, which the env's
    ``shares_ccl`` mode uses too), applied to the decoded observation.
    """
    return allocation.cannot_follow(meas["saturated"], meas["power_demand_w"], in_service(meas), rated_power_w)
