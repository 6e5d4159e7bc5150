"""Reference controllers of the benchmark, as policies with SB3's ``predict`` interface.

``make_baseline(name, layout)`` builds one from its name: ``uniform``, ``proportional``,
``ccl`` (the paper's setting case 1) and ``ccl_tcl`` (setting case 2), and the stronger ones
that bound the benchmark's question: ``prop_ccl``, ``teq_ccl``, ``teq_ccl_ff``, ``teq_ccl_aw`` (with an
anti-windup that knows the torque rate limit), ``teq_tfb`` (with fast zero-sum thrust feedback), ``ccl_tcl_ff``,
the decentralised ``dec_ccl``, and the privileged references ``oracle`` and ``search`` (ranked apart; the
search is the task's ceiling).
"""

from __future__ import annotations

from apc_env.envs.observation import ObservationLayout

from .base import BaselinePolicy, Policy
from .ccl import CCLPolicy, CompensationLoop
from .ccl_tcl import CCLTCLPolicy, ThrustBalancer
from .ccl_tcl_ff import CCLTCLFFPolicy
from .dec_ccl import DecCCLPolicy
from .oracle import OraclePolicy
from .prop_ccl import PropCCLPolicy
from .proportional import ProportionalPolicy
from .search import SearchPolicy
from .teq_ccl import TeqCCLFFPolicy, TeqCCLPolicy
from .teq_ccl_aw import TeqCCLAWPolicy
from .teq_tfb import TeqTFBPolicy
from .uniform import UniformPolicy

BASELINES: dict[str, type[BaselinePolicy]] = {
    "uniform": UniformPolicy,
    "proportional": ProportionalPolicy,
    "ccl": CCLPolicy,
    "ccl_tcl": CCLTCLPolicy,
    "prop_ccl": PropCCLPolicy,
    "teq_ccl": TeqCCLPolicy,
    "teq_ccl_ff": TeqCCLFFPolicy,
    "teq_ccl_aw": TeqCCLAWPolicy,
    "teq_tfb": TeqTFBPolicy,
    "ccl_tcl_ff": CCLTCLFFPolicy,
    "dec_ccl": DecCCLPolicy,
    "oracle": OraclePolicy,
    "search": SearchPolicy,
}


def make_baseline(name: str, layout: ObservationLayout) -> BaselinePolicy:
    """The baseline called ``name`` for observations of ``layout``."""
    try:
        cls = BASELINES[name]
    except KeyError:
        raise ValueError(f"unknown baseline {name!r}; known: {', '.join(BASELINES)}") from None
    return cls(layout)


__all__ = [
    "BASELINES", "BaselinePolicy", "CCLPolicy", "CCLTCLPolicy", "CompensationLoop", "Policy",
    "ProportionalPolicy", "ThrustBalancer", "UniformPolicy", "make_baseline",
]
