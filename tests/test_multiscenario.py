"""agents.multiscenario.ScenarioMix: a concatenation of SB3 bridges steps each part as if alone."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.multiscenario import ScenarioMix  # noqa: E402
from agents.sb3_bridge import make_sb3_vec_env  # noqa: E402

SHORT = {"episode_s": 2.0, "eval_start_s": 0.5, "signal_start_s": 0.5}


def _parts():
    return [make_sb3_vec_env(2, scenario="train_3x3_short", info_keys=(), **SHORT),
            make_sb3_vec_env(3, scenario="train_field", info_keys=(), **SHORT)]


def test_mix_equals_its_parts_through_episode_ends():
    mix, alone = ScenarioMix(_parts()), _parts()
    mix.seed(7)
    for k, p in enumerate(alone):
        p.seed(7 + (0, 2)[k])  # env j of the mix gets seed 7 + j
    obs = mix.reset()
    assert np.array_equal(obs, np.concatenate([p.reset() for p in alone]))
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(25):  # past the 20-step episodes: autoresets in both parts
        action = rng.uniform(-1.0, 1.0, (5, *mix.action_space.shape)).astype(np.float32)
        mix.step_async(action)
        o, r, d, infos = mix.step_wait()
        outs = []
        for p, s in zip(alone, (slice(0, 2), slice(2, 5))):
            p.step_async(action[s])
            outs.append(p.step_wait())
        assert np.array_equal(o, np.concatenate([x[0] for x in outs]))
        assert np.array_equal(r, np.concatenate([x[1] for x in outs]))
        assert np.array_equal(d, np.concatenate([x[2] for x in outs]))
        assert len(infos) == 5
        ended += int(d.sum())
        for got, want in zip(infos, [i for x in outs for i in x[3]]):
            assert got.keys() == want.keys()
            if "terminal_observation" in got:
                assert np.array_equal(got["terminal_observation"], want["terminal_observation"])
    assert ended == 5 and d.dtype == bool  # each env's episode ended once
