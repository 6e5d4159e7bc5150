"""``agents.profile_training``'s kernel clock: it times the env's compiled kernels only inside the
training env's reset and step, and puts every kernel and method back."""

import importlib

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents import profile_training  # noqa: E402
from agents.sb3_bridge import make_sb3_vec_env  # noqa: E402
from agents.wrappers import StepTimer  # noqa: E402


def _originals():
    found = {(m, n): getattr(importlib.import_module(m), n) for m, names in profile_training._KERNELS.items() for n in names}
    found.update({("StepTimer", n): StepTimer.__dict__[n] for n in ("reset", "step_wait")})
    return found


def test_kernel_clock_counts_inside_the_timer_only_and_restores():
    before = _originals()
    plain = make_sb3_vec_env(2, seed=0, scenario="paper_13", info_keys=())
    timed = StepTimer(make_sb3_vec_env(2, seed=0, scenario="paper_13", info_keys=()))
    actions = np.zeros((2, 9), np.float32)
    with profile_training._kernel_clock() as clock:
        plain.reset()
        for _ in range(12):
            plain.step(actions)
        assert clock["kernels_s"] == 0.0  # no StepTimer around these steps
        timed.reset()
        for _ in range(12):  # past a wake tick
            timed.step(actions)
        assert 0.0 < clock["kernels_s"] <= timed.seconds
    assert _originals() == before
