"""A training scenario mix as one batch: the SB3 bridge over one vector env whose farms play
different scenarios steps each farm as a bridge of its scenario alone would."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.sb3_bridge import make_sb3_vec_env  # noqa: E402

SHORT = {"episode_s": 2.0, "eval_start_s": 0.5, "signal_start_s": 0.5}


def test_one_batch_mix_equals_each_scenario_alone_through_episode_ends():
    from apc_env.scenario import load_scenario

    first = load_scenario("train_3x3_short", **SHORT)
    short = load_scenario("train_field", episode_s=1.5, eval_start_s=0.5, signal_start_s=0.5)  # overrides: per entry
    mix = make_sb3_vec_env(5, scenario=[first] * 2 + [short] * 3, info_keys=())
    alone = [make_sb3_vec_env(2, scenario=first, info_keys=()), make_sb3_vec_env(3, scenario=short, info_keys=())]
    mix.seed(7)
    for k, p in enumerate(alone):
        p.seed(7 + (0, 2)[k])  # env j of the mix gets seed 7 + j
    obs = mix.reset()
    assert np.array_equal(obs, np.concatenate([p.reset() for p in alone]))
    rng = np.random.default_rng(0)
    ended = np.zeros(5, int)
    for _ in range(45):  # past the 20- and 15-step episodes: autoresets at different steps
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
        ended += d
        for got, want in zip(infos, [i for x in outs for i in x[3]]):
            assert got.keys() == want.keys()
            if "terminal_observation" in got:
                assert np.array_equal(got["terminal_observation"], want["terminal_observation"])
    assert list(ended) == [2, 2, 3, 3, 3] and d.dtype == bool


def test_training_mix_is_one_vector_env():
    """The shipped PPO config's two scenarios step as one batch of its 64 farms."""
    from agents.common import make_farms
    from agents.train import resolve_args

    args = resolve_args("ppo", "ppo")
    farms = make_farms(args)
    assert args.num_envs >= 64 and farms.num_envs == args.num_envs
    names = [sc.name for sc in farms.venv.base_scenarios]
    per = args.num_envs // len(args.scenarios())
    assert names == [n for n in args.scenarios() for _ in range(per)]
    farms.close()
