"""RL agents: strict configs, action wrappers, local observations, loading, and smoke training
of ppo, sac and ppo-ma (train, save, reload, resume, evaluate), determinism.

Runs are tiny (30 s episodes, a few thousand steps, 16-unit networks, one torch thread,
``tests/_tiny.py``) so that the whole file takes well under a minute or two on 2 cores. The
model files' safety is ``tests/test_model_files.py``; exact resumes are ``tests/test_resume.py``.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import signal
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")
import torch  # noqa: E402
from safetensors.torch import load_file  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

import apc_env  # noqa: E402,F401
from _tiny import SHORT, tiny_config  # noqa: E402
from agents.algos import ALGORITHMS, args_class  # noqa: E402
from agents.config import ENV_ID, agents_config_dir, load_config  # noqa: E402
from agents.features import augment_global, local_tracking_features  # noqa: E402
from agents.loading import load_network, load_policy, policy_info  # noqa: E402
from agents.multiagent import SharedPolicyVecEnv, local_observations, turbine_positions  # noqa: E402
from agents.normalization import ObsNormalizer  # noqa: E402
from agents.train import train  # noqa: E402
from agents.wrappers import Dispatch, DispatchWrapper, ResidualDispatch  # noqa: E402
from apc_env.app import evaluate  # noqa: E402
from apc_env.metrics import Trajectory, compute_metrics  # noqa: E402
from apc_env.scenario import load_scenario  # noqa: E402


def _short():
    return load_scenario("train_3x3_short", **SHORT)


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(False)


_tiny = tiny_config


def _rows(run: Path) -> list[dict[str, str]]:
    import csv

    with (run / "evaluations.csv").open() as f:
        return list(csv.DictReader(f))


def _mean_rmse(results) -> float:
    return float(np.mean([r.metrics["tracking_rmse_pct"] for r in results]))


def _mean_score(results) -> float:
    return float(np.mean([r.metrics["score"] for r in results]))


def _val():
    """The tiny runs' evaluation scenario (tests/_tiny.py)."""
    return load_scenario("val_easy", **SHORT)


# ---------------------------------------------------------------------------- configs

@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_shipped_configs_load(algo):
    name, args = load_config(agents_config_dir() / ALGORITHMS[algo].config, args_class(algo), algo=algo)
    assert name == algo and args.total_timesteps > 0


@pytest.mark.parametrize("path", sorted(agents_config_dir().glob("*.yaml")), ids=lambda p: p.name)
def test_every_agent_config_loads(path):
    """Every config in configs/agents, the shipped ones and the from-scratch and reference ones, loads strictly."""
    from agents.config import load_agent_config

    algo, args = load_agent_config(path)
    assert algo in ALGORITHMS and args.total_timesteps > 0
    if args.env_action_mode != "demand":
        assert args.action_mode == "absolute" and args.env_kwargs()["action_mode"] == args.env_action_mode


def _write(tmp_path, data) -> Path:
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_config_is_strict(tmp_path):
    base = yaml.safe_load((agents_config_dir() / "ppo.yaml").read_text())
    Args = args_class("ppo")
    bad = copy.deepcopy(base)
    bad[ENV_ID]["learning_rat"] = 1e-3
    with pytest.raises(ValueError, match=r"learning_rat: unknown key \(did you mean 'learning_rate'\?\)"):
        load_config(_write(tmp_path, bad), Args)
    bad = copy.deepcopy(base)
    del bad[ENV_ID]["gamma"]
    with pytest.raises(ValueError, match="gamma: missing key"):
        load_config(_write(tmp_path, bad), Args)
    bad = copy.deepcopy(base)
    bad[ENV_ID]["n_steps"] = "256"
    with pytest.raises(ValueError, match="n_steps: must be an integer"):
        load_config(_write(tmp_path, bad), Args)
    for mode, message in (("residual_nope", "residual on 'nope'"), ("residual_oracle", "non-privileged"),
                          ("relative", "expected absolute, incremental, residual_<baseline> or zero_sum_residual_<baseline>")):
        bad = copy.deepcopy(base)
        bad[ENV_ID]["action_mode"] = mode
        with pytest.raises(ValueError, match=message):
            load_config(_write(tmp_path, bad), Args)
    bad = copy.deepcopy(base)
    bad[ENV_ID]["env_action_mode"] = "logits"
    with pytest.raises(ValueError, match="env_action_mode: expected one of demand, shares, shares_ccl"):
        load_config(_write(tmp_path, bad), Args)
    bad = copy.deepcopy(base)
    bad[ENV_ID]["env_action_mode"] = "shares"  # the residual composes demands, not logits
    with pytest.raises(ValueError, match="env_action_mode 'shares' takes logits.*action_mode must be 'absolute'"):
        load_config(_write(tmp_path, bad), Args)
    bad = copy.deepcopy(base)
    del bad[ENV_ID]["env_action_mode"]
    with pytest.raises(ValueError, match="env_action_mode: missing key"):
        load_config(_write(tmp_path, bad), Args)
    bad = copy.deepcopy(base)
    bad[ENV_ID]["eval_seeds"] = [3]
    with pytest.raises(ValueError, match="eval_seeds"):
        load_config(_write(tmp_path, bad), Args)
    bad = copy.deepcopy(base)
    bad["extra"] = 1
    with pytest.raises(ValueError, match="extra: unknown key"):
        load_config(_write(tmp_path, bad), Args)
    with pytest.raises(ValueError, match="is for 'ppo', not 'sac'"):
        load_config(_write(tmp_path, base), args_class("sac"), algo="sac")
    dup = tmp_path / "dup.yaml"
    dup.write_text("version: 1\nalgo: ppo\nalgo: sac\n")
    with pytest.raises(ValueError, match="duplicate key 'algo'"):
        load_config(dup, Args)
    evil = tmp_path / "evil.yaml"
    evil.write_text("version: 1\nalgo: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_config(evil, Args)


# ---------------------------------------------------------------------------- wrappers

@pytest.mark.parametrize("baseline", ["uniform", "ccl_tcl", "teq_ccl", "teq_ccl_aw", "teq_tfb"])
def test_residual_with_zero_correction_is_the_baseline(baseline):
    sc = _short()
    env = ResidualDispatch(gym.make(ENV_ID, scenario=sc), baseline, 0.2)
    obs, _ = env.reset(seed=10000)
    powers = []
    for _ in range(sc.n_steps):
        obs, _, _, trunc, info = env.step(np.zeros(9, np.float32))
        powers.append(info["farm_power_w"])
    assert trunc
    ref = evaluate(baseline, sc, [10000], record=True, score=False)[0].record["farm_power_w"]
    np.testing.assert_array_equal(np.array(powers), ref)


@pytest.mark.parametrize("mode", ["residual_teq_tfb", "zero_sum_residual_teq_tfb"])
@pytest.mark.parametrize("scenario", ["val_easy", "val_field"])
def test_zero_residual_network_on_teq_tfb_is_teq_tfb_evaluated(scenario, mode):
    """A zero shared network (ARS's first policy) in a residual mode on teq_tfb scores as teq_tfb itself, bitwise,
    through the evaluation path (every metric and return; val_field has the 1 s SCADA delay teq_tfb identifies)."""
    from agents.ars import SharedNetwork
    from agents.policies import SharedAgentPolicy
    from apc_env.evaluation import evaluate as evaluate_policy
    from baselines import make_baseline

    sc = load_scenario(scenario, **SHORT)
    layout = gym.make(ENV_ID, scenario=sc).unwrapped.obs_layout
    space = gym.spaces.Box(-np.inf, np.inf, (local_tracking_features_size(layout),), dtype=np.float32)
    network = SharedNetwork(space, [16])

    def agent(lay):
        return SharedAgentPolicy(network, lay, None, mode, 0.02, "relative")

    _metrics_equal(evaluate_policy(agent, sc, [10000, 10001]),
                   evaluate_policy(lambda lay: make_baseline("teq_tfb", lay), sc, [10000, 10001]))


def local_tracking_features_size(layout) -> int:
    from agents.features import local_feature_size

    return local_feature_size(layout, "relative")


def test_residual_on_teq_tfb_tells_it_the_applied_demands(monkeypatch):
    """With a residual on every turbine, teq_tfb still finds its SCADA delay from the echo of the demands the env
    applied (0 steps on val_easy), so its thrust feedback stays on; not told, it would find no echo (the delay
    longer than its window) and switch the feedback off."""
    from baselines.base import BaselinePolicy

    sc = load_scenario("val_easy", **SHORT)

    def delays(comp: Dispatch) -> list[int]:
        env = gym.make(ENV_ID, scenario=sc)
        obs, _ = env.reset(seed=10000)
        rng = np.random.default_rng(0)
        state, out = None, []
        for k in range(120):
            a, state = comp.act(obs[None], state, np.array([k == 0]), rng.uniform(-1, 1, (1, 9)))
            obs, *_ = env.step(a[0])
            out.append(int(state[0, comp.baseline.slices["delay"]][0]))
        return out

    layout = gym.make(ENV_ID, scenario=sc).unwrapped.obs_layout
    told = delays(Dispatch("residual_teq_tfb", layout, 0.02))
    assert told[40:] == [0] * 80
    comp = Dispatch("residual_teq_tfb", layout, 0.02)
    monkeypatch.setattr(comp.baseline, "record_applied", BaselinePolicy.record_applied.__get__(comp.baseline))
    assert set(delays(comp)[40:]) == {comp.baseline.echo_window}


def test_zero_sum_residual_moves_load_between_turbines_in_service():
    """zero_sum_residual_<baseline>: the corrections sum to zero over the turbines in service, none for a turbine
    out of service, each at most 2 residual_scale P_rated."""
    sc = load_scenario("val_field", **SHORT)
    layout = gym.make(ENV_ID, scenario=sc).unwrapped.obs_layout
    comp = Dispatch("zero_sum_residual_uniform", layout, 0.02)
    obs = np.zeros((2, layout.size), np.float32)
    obs[:, layout.slices["farm_reference_w"]] = 0.5
    obs[:, layout.slices["in_service"]] = 1.0
    obs[1, layout.slices["in_service"].start + 4] = 0.0
    base, _ = comp.baseline.predict(obs)
    c = np.random.default_rng(0).uniform(-3, 3, (2, 9))
    a, _ = comp.act(obs, None, np.ones(2, bool), c)
    move = (a.astype(float) - base) / 2.0  # in P_rated
    np.testing.assert_allclose(move.sum(axis=1), 0.0, atol=1e-6)
    assert move[1, 4] == 0.0 and np.abs(move).max() <= 2 * 0.02 + 1e-6
    np.testing.assert_allclose(move[0], 0.02 * (np.clip(c[0], -1, 1) - np.clip(c[0], -1, 1).mean()), atol=1e-6)


def test_residual_correction_is_bounded():
    layout = gym.make(ENV_ID, scenario=_short()).unwrapped.obs_layout
    comp = Dispatch("residual_uniform", layout, 0.2)
    obs = np.zeros((1, layout.size), np.float32)
    obs[0, layout.slices["farm_reference_w"]] = 0.5
    base, _ = comp.baseline.predict(obs)
    a, _ = comp.act(obs, None, np.ones(1, bool), np.full((1, 9), 5.0))  # clipped to c = 1: +0.2 P_rated = +0.4
    np.testing.assert_allclose(a - base, 0.4, rtol=1e-6)


def test_incremental_dispatch_integrates_bounded_steps():
    """Incremental: the first step starts from the observed demands; then each step adds at most 2 scale."""
    sc = _short()
    env = DispatchWrapper(gym.make(ENV_ID, scenario=sc), "incremental", 0.01)
    obs, info = env.reset(seed=3)
    start = info["power_demand_w"].copy()
    _, _, _, _, info = env.step(np.full(9, 5.0, np.float32))  # clipped to +1: +0.01 P_rated = +50 kW
    np.testing.assert_allclose(info["power_demand_w"], np.minimum(start + 5e4, 5e6), rtol=1e-6)
    _, _, _, _, info = env.step(np.full(9, -0.5, np.float32))
    np.testing.assert_allclose(info["power_demand_w"], np.minimum(start + 2.5e4, 5e6), rtol=1e-6)
    layout = env.unwrapped.obs_layout
    d = Dispatch("incremental", layout, 0.01)
    o = np.zeros((2, layout.size), np.float32)
    o[:, layout.slices["power_demand_w"]] = 0.5
    a, state = d.act(o, None, np.ones(2, bool), np.zeros((2, 9)))
    np.testing.assert_allclose(a, 0.0, atol=1e-7)  # demand 0.5 P_rated is action 0
    a, state = d.act(o, state, np.array([False, True]), np.ones((2, 9)))
    np.testing.assert_allclose(a, 0.02, atol=1e-7)


def test_frame_stack_matches_the_wrapper():
    from agents.features import FrameStack, FrameStackVecEnv
    from agents.sb3_bridge import make_sb3_vec_env

    venv = make_sb3_vec_env(2, seed=5, info_keys=(), scenario=_short())
    stacked = FrameStackVecEnv(make_sb3_vec_env(2, seed=5, info_keys=(), scenario=_short()), 3)
    raw, st = venv.reset(), stacked.reset()
    frames, x = FrameStack(3).push(None, raw, None)
    np.testing.assert_array_equal(st, x)
    np.testing.assert_array_equal(st[:, : raw.shape[1]], raw)  # the first frame repeats
    for k in range(sc_steps := _short().n_steps):
        act = np.full((2, 9), 0.1 * np.sin(k), np.float32)
        venv.step_async(act), stacked.step_async(act)
        raw, _, dones, _ = venv.step_wait()
        st, _, dones_s, infos = stacked.step_wait()
        frames, x = FrameStack(3).push(frames, raw, dones)
        np.testing.assert_array_equal(st, x)
    assert k == sc_steps - 1 and dones_s.all() and infos[0]["terminal_observation"].shape == (3 * raw.shape[1],)


# ---------------------------------------------------------------------------- multi-agent

@pytest.mark.parametrize("overrides", [{}, {"rows": 4, "cols": 2, "spacing_d": 6.0}])
def test_local_observations_match_the_parallel_env(overrides):
    sc = load_scenario("train_3x3_short", **SHORT, **overrides)
    env = apc_env.parallel_env(scenario=sc)
    layout = env.env.obs_layout
    obs, _ = env.reset(seed=3)
    assert obs["turbine_0"].shape == (20,)
    rng = np.random.default_rng(0)
    for _ in range(5):
        local = local_observations(env.state()[None], layout, turbine_positions(sc))[0]
        np.testing.assert_array_equal(local, np.stack([obs[a] for a in env.possible_agents]))
        obs, *_ = env.step({a: rng.uniform(-1, 1, 1).astype(np.float32) for a in env.agents})


def _observation_after_random_steps(seed: int, steps: int = 60):
    """(layout, observation) of the short scenario after ``steps`` random actions from ``seed``."""
    env = gym.make(ENV_ID, scenario=_short())
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        obs, *_ = env.step(env.action_space.sample())
    return env.unwrapped.obs_layout, obs


def test_tracking_features_agree_between_single_and_local():
    layout, obs = _observation_after_random_steps(1)
    glob = augment_global(obs[None], layout, "tracking")[0, layout.size:]
    assert glob.shape == (9 + 4,)
    meas = layout.decode(obs)
    np.testing.assert_allclose(glob[:9], (meas["power_demand_w"] - meas["power_w"]) / 5e6, atol=1e-6)
    np.testing.assert_allclose(glob[9], (meas["farm_reference_w"] - meas["reference_lag1_w"]) / 45e6, atol=1e-7)
    np.testing.assert_allclose(glob[12], (meas["farm_reference_next_w"] - meas["farm_reference_w"]) / 45e6, atol=1e-7)
    local = local_tracking_features(local_observations(obs[None], layout), layout)[0]
    np.testing.assert_array_equal(local[:, 0], glob[:9])
    np.testing.assert_array_equal(local[:, 1:], np.broadcast_to(glob[9:], (9, 4)))


def test_relative_features_are_deviations_from_the_farm_mean():
    from agents.features import RELATIVE_KEYS, global_size, local_feature_size
    from agents.multiagent import local_features

    layout, obs = _observation_after_random_steps(2)
    local = local_features(obs[None], layout, "relative")[0]
    assert local.shape == (9, local_feature_size(layout, "relative"))
    tracking = local_features(obs[None], layout, "tracking")[0]
    np.testing.assert_array_equal(local[:, : tracking.shape[1]], tracking)
    rel = local[:, tracking.shape[1] :]
    s = layout.slices
    for j, key in enumerate(RELATIVE_KEYS):
        v = obs[s[key]]
        np.testing.assert_allclose(rel[:, j], v - v.mean(), atol=1e-6)
    glob = augment_global(obs[None], layout, "relative")[0]
    assert glob.shape == (global_size(layout, "relative"),)
    np.testing.assert_array_equal(glob[-9 * len(RELATIVE_KEYS) :].reshape(len(RELATIVE_KEYS), 9), rel.T)


@pytest.mark.parametrize("mode", ["absolute", "residual_teq_ccl"])
def test_batched_shared_env_equals_the_parallel_env(mode):
    """The batched training env (agent axis folded into the batch) gives each slot exactly the observations,
    rewards and episode ends of the PettingZoo env's agent, farm m seeded seed + m, over an episode end."""
    sc, n_farms, ltw = _short(), 2, 0.3
    venv = SharedPolicyVecEnv(n_farms, {"scenario": sc}, action_mode=mode, residual_scale=0.05, use_positions=True,
                              local_thrust_weight=ltw)
    venv.seed(7)
    obs = venv.reset()
    farms = [apc_env.parallel_env(scenario=sc, local_thrust_weight=ltw) for _ in range(n_farms)]
    layout = farms[0].env.obs_layout
    dispatch = [Dispatch(mode, layout, 0.05) for _ in farms]
    states, starts = [None] * n_farms, [True] * n_farms
    local = [f.reset(seed=7 + m)[0] for m, f in enumerate(farms)]
    rng = np.random.default_rng(1)
    for k in range(sc.n_steps + 20):
        expected = np.concatenate([np.stack([lo[a] for a in farms[0].possible_agents]) for lo in local])
        np.testing.assert_array_equal(obs, expected)
        act = rng.uniform(-1, 1, (n_farms * 9, 1)).astype(np.float32)
        obs, rew, dones, infos = venv.step(act)
        for m, farm in enumerate(farms):
            out = act[m * 9 : (m + 1) * 9, 0].astype(np.float64)[None]
            a, states[m] = dispatch[m].act(farm.state()[None], states[m], np.array([starts[m]]), out)
            lo, r, _, trunc, _ = farm.step(dict(zip(farm.possible_agents, a[0, :, None])))
            np.testing.assert_array_equal(rew[m * 9 : (m + 1) * 9], np.float32([r[x] for x in farm.possible_agents]))
            done = trunc["turbine_0"]
            assert all(dones[m * 9 : (m + 1) * 9] == done)
            starts[m] = done
            if done:
                final = np.stack([lo[x] for x in farm.possible_agents])
                np.testing.assert_array_equal(np.stack([infos[m * 9 + i]["terminal_observation"] for i in range(9)]), final)
                lo, _ = farm.reset()
            local[m] = lo
    assert k == sc.n_steps + 19


# ---------------------------------------------------------------------------- smoke runs

@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ppo")
    torch.set_num_threads(1)
    config = _tiny("ppo", tmp)
    model = train("ppo", config, tmp / "run", progress=False)
    return config, model


def test_ppo_trains_saves_and_reloads(ppo_run):
    config, model = ppo_run
    run = model.parent
    assert model == run / "model"
    for name in ("config.yaml", "evaluations.csv", "timing.json"):
        assert (run / name).is_file(), name
    assert sorted(p.name for p in model.iterdir()) == ["config.yaml", "model.json", "policy.safetensors", "vecnormalize.npz"]
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["step_000000512", "step_000001024"]
    ckpt = run / "checkpoints" / "step_000001024"
    assert sorted(p.name for p in ckpt.iterdir()) == ["arrays.npz", "model", "optimizers.safetensors", "state.json"]
    assert json.loads((ckpt / "state.json").read_text())["step"] == 1024
    rows = _rows(run)
    assert [int(r["step"]) for r in rows] == [0, 512, 1024]
    assert set(rows[0]) >= {"step", "env_steps", "score", "score:val_easy", "gate_pass_fraction", "tracking_mae_pct"}
    # load_policy reproduces the last evaluation's primary score (normalisation and residual composition at
    # predict time), given the run folder or its model folder
    for path in (run, model):
        again = evaluate(str(path), _val(), [10000, 10001])
        assert _mean_score(again) == pytest.approx(float(rows[-1]["score"]), rel=1e-9)
    assert policy_info(model) == {"algo": "ppo", "action_mode": "residual_teq_ccl", "env_action_mode": "demand",
                                  "env_kwargs": {"version": 1}, "n_turbines": 9, "env_id": ENV_ID}
    layout_4x2 = gym.make(ENV_ID, scenario="test_easy_4x2").unwrapped.obs_layout
    with pytest.raises(ValueError, match="trained on 9 turbines"):
        load_policy(model, layout_4x2)
    from apc_env.app.agents_report import curves, plot_curves

    data = curves([run, run], ["a", "b"])
    assert data["a"]["env_steps"] == [0, 512, 1024] and data["a"]["ci"] == [0.0, 0.0, 0.0]
    assert plot_curves(data, {"ccl_tcl": 100.0}, run / "curve.png", "t").stat().st_size > 1000


def test_validation_aggregate_reads_the_final_evaluations(ppo_run, tmp_path):
    """The RL-paper table of the final validation evaluations: the run's own final scores, rliable's IQM and a
    bootstrap CI that brackets it, against the baselines on the same episodes (computed once, then cached)."""
    from apc_env.app import agents_report as rep

    _, model = ppo_run
    run = model.parent
    cache = tmp_path / "levels.json"
    agg = rep.validation_aggregate([run], cache)
    final = rep.read_curve(run)[-1]
    entry = agg["configs"][run.name]
    assert entry["per_task_mean"] == {"val_easy": final["score:val_easy"]}
    point, lo, hi = entry["iqm"]
    assert point == pytest.approx(final["score:val_easy"]) and lo <= point <= hi
    assert set(json.loads(cache.read_text())["per_scenario"]) == set(rep.LEVELS)
    assert rep.validation_aggregate([run], cache)["baselines"] == agg["baselines"]  # from the cache
    assert "Validation scenarios" in rep.test_markdown(agg, [10000, 10001], "Validation scenarios")


def test_loaded_network_is_the_trained_one(ppo_run, tmp_path):
    """The network rebuilt from the config holds exactly the saved tensors, and loading leaves torch's RNG alone."""
    _, model_dir = ppo_run
    before = torch.get_rng_state()
    folder, network = load_network(model_dir)
    assert torch.equal(before, torch.get_rng_state())
    saved = load_file(model_dir / "policy.safetensors")
    state = network.state_dict()
    assert saved.keys() == state.keys() and all(torch.equal(saved[k], state[k]) for k in saved)
    assert (folder.algo, folder.observation_shape, folder.action_shape) == ("ppo", (9 * 9 + 9 + 9 + 4,), (9,))


def _metrics_equal(a, b) -> None:
    """Two lists of RunResults with bitwise equal metrics and returns."""
    assert [r.seed for r in a] == [r.seed for r in b]
    for x, y in zip(a, b):
        assert x.metrics == y.metrics and x.episode_return == y.episode_return and x.meta == y.meta


@pytest.mark.parametrize("baseline", ["teq_ccl", "teq_ccl_aw", "teq_tfb"])
def test_evaluating_scenarios_together_equals_evaluating_them_apart(baseline):
    """evaluate_together (one predict call per step over every scenario's batch) gives a baseline's runs of
    evaluate on each scenario alone, bitwise (the stateful teq_ccl_aw and teq_tfb keep a state row per
    farm); scenarios of different lengths are refused."""
    from apc_env.evaluation import evaluate_together
    from apc_env.evaluation import evaluate as evaluate_policy
    from baselines import make_baseline

    def factory(layout):
        return make_baseline(baseline, layout)

    scenarios = [load_scenario(n, **SHORT) for n in ("val_easy", "val_ccl_saturates", "val_field")]
    together = evaluate_together(factory, scenarios, [10000, 10001])
    for sc, runs in zip(scenarios, together):
        _metrics_equal(runs, evaluate_policy(factory, sc, [10000, 10001]))
    with pytest.raises(ValueError, match="episode length"):
        evaluate_together(factory, [scenarios[0], load_scenario("val_easy", **{**SHORT, "episode_s": 40.0})], [0])


def test_policies_evaluated_in_one_env_equal_each_alone():
    """evaluate_policies_together (several baselines' farms in one env, each policy called on its own block
    of rows) gives every run of evaluate_together of that policy alone, bitwise (stateful and stateless
    ones, an outage scenario among them); policies of different envs and planners are refused."""
    from apc_env.evaluation import evaluate_policies_together, evaluate_together
    from baselines import make_baseline

    def factory(name):
        f = lambda layout: make_baseline(name, layout)  # noqa: E731
        f.__name__ = name
        return f

    names = ["uniform", "teq_tfb", "ccl_tcl", "teq_ccl_aw"]
    scenarios = [load_scenario(n, **SHORT) for n in ("val_easy", "val_field")]
    together = evaluate_policies_together([factory(n) for n in names], scenarios, [10000, 10001])
    for name, per_policy in zip(names, together):
        alone = evaluate_together(factory(name), scenarios, [10000, 10001])
        for runs, ref in zip(per_policy, alone):
            assert [r.policy for r in runs] == [name, name]
            _metrics_equal(runs, ref)

    class Privileged:
        env_kwargs = {"privileged": True}

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros((len(obs), 9), np.float32), None

    with pytest.raises(ValueError, match="different envs"):
        evaluate_policies_together([factory("uniform"), Privileged()], scenarios[:1], [0])
    search = factory("search")
    with pytest.raises(ValueError, match="plans on the simulator"):
        evaluate_policies_together([factory("uniform"), search], scenarios[:1], [0])


def test_training_evaluation_batches_scenarios_bitwise(ppo_run):
    """A trained network evaluated on several scenarios at once, in blocks of one scenario's batch (as
    Run.evaluate does), acts as when each scenario is evaluated alone; the fast deterministic path
    (MeanAction) is SB3's predict bitwise."""
    from agents.policies import MeanAction
    from agents.runner import batch_groups
    from apc_env.evaluation import evaluate_together
    from apc_env.evaluation import evaluate as evaluate_policy

    _, model_path = ppo_run
    scenarios = [load_scenario(n, **SHORT) for n in ("val_easy", "val_tcl_saturates")]
    assert batch_groups([0, 1], scenarios) == [[0, 1]]

    def blocked(layout):
        policy = load_policy(model_path, layout)
        policy.block_farms = 2
        return policy

    together = evaluate_together(blocked, scenarios, [10000, 10001])
    for sc, runs in zip(scenarios, together):
        _metrics_equal(runs, evaluate_policy(lambda layout: load_policy(model_path, layout), sc, [10000, 10001]))
    _, network = load_network(model_path)
    assert MeanAction.applies(network)
    x = np.random.default_rng(0).standard_normal((7, network.observation_space.shape[0])).astype(np.float32)
    for rows in (1, 3, 7):
        np.testing.assert_array_equal(MeanAction(network)(x[:rows]), network.predict(x[:rows], deterministic=True)[0])


def test_a_loaded_network_has_no_optimizer_and_acts_as_built_for_training():
    """A network loaded to act is built without an optimizer (torch's first one imports torch._dynamo, about a
    second), and acts exactly as the same tensors in the network built for training (with its Adam)."""
    from agents.common import NoOptimizer
    from agents.loading import build_network
    from agents.modelfile import load_tensors_into, read_policy_tensors

    folder, network = load_network(MODELS / "ppo_residual_teq_ccl" / "seed1")
    assert isinstance(network.optimizer, NoOptimizer)
    trained = build_network(folder)
    assert not isinstance(trained.optimizer, NoOptimizer)
    load_tensors_into(trained, read_policy_tensors(folder, trained), folder.policy_file)
    trained.set_training_mode(False)
    x = np.random.default_rng(1).standard_normal((9, network.observation_space.shape[0])).astype(np.float32)
    np.testing.assert_array_equal(network.predict(x, deterministic=True)[0], trained.predict(x, deterministic=True)[0])


def test_compiled_normaliser_equals_numpy_bitwise():
    """The normaliser's compiled pass equals its numpy formula to the bit: float32 and float64 batches,
    values beyond the clip, signed zeros, NaN and infinities; a 1-D observation takes the numpy path."""
    rng = np.random.default_rng(3)
    for b, d in ((1, 1), (7, 103), (630, 40), (20, 151)):
        norm = ObsNormalizer(rng.normal(size=d) * 10, rng.uniform(0.0, 2.0, d) ** 3, 5.0, 1e-8)
        for dtype in (np.float32, np.float64):
            x = (rng.normal(size=(b, d)) * 100).astype(dtype)
            x.flat[rng.integers(0, x.size, 5)] = [np.nan, np.inf, -np.inf, 0.0, -0.0]
            got, ref = norm(x), norm.numpy(x)
            assert got.dtype == ref.dtype == np.float32
            assert np.array_equal(got.view(np.uint32), ref.view(np.uint32)), (b, d, dtype)
        assert np.array_equal(norm(x[0]), norm.numpy(x[0]), equal_nan=True)


def test_loaded_residual_policy_equals_the_wrapper(ppo_run):
    """Evaluating the loaded policy == running its network through the dispatch wrapper."""
    _, model_path = ppo_run
    sc = _short()
    folder, model = load_network(model_path)
    args = folder.args
    norm = ObsNormalizer.from_file(model_path / "vecnormalize.npz")
    env = DispatchWrapper(gym.make(ENV_ID, scenario=sc), args.action_mode, args.residual_scale)
    layout = env.unwrapped.obs_layout
    obs, _ = env.reset(seed=10000)
    rec = {k: [] for k in ("time_s", "farm_reference_w", "farm_power_w", "thrust_n", "saturated", "power_w")}
    for _ in range(sc.n_steps):
        correction, _ = model.predict(norm(augment_global(obs[None], layout, args.obs_features)), deterministic=True)
        obs, _, _, _, info = env.step(correction[0])
        for k in rec:
            rec[k].append(info[k])
    traj = Trajectory(**{k: np.array(v) for k, v in rec.items()}, control_dt_s=sc.control_dt_s)
    wrapped = compute_metrics(traj, eval_start_s=sc.eval_start_s)["tracking_rmse_pct"]
    direct = evaluate(str(model_path), sc, [10000], score=False)[0].metrics["tracking_rmse_pct"]
    assert direct == pytest.approx(wrapped, rel=1e-6)


def test_ppo_resume_continues_with_statistics(ppo_run, tmp_path):
    config, model = ppo_run
    run = tmp_path / "run"
    shutil.copytree(model.parent, run)
    before = np.load(run / "checkpoints" / "step_000001024" / "model" / "vecnormalize.npz")
    train("ppo", config, run, total_steps=2048, resume=True, progress=False)
    steps = [int(r["step"]) for r in _rows(run)]
    assert steps == [0, 512, 1024, 1536, 2048]
    assert json.loads((run / "checkpoints" / "step_000002048" / "state.json").read_text())["resumed_from"] == "step_000001024"
    after = np.load(run / "model" / "vecnormalize.npz")
    # statistics continued from the checkpoint: +num_envs per step, and no extra reset on resume
    assert float(after["obs_count"]) == pytest.approx(float(before["obs_count"]) + (2048 - 1024))
    assert float(after["ret_count"]) > float(before["ret_count"])
    assert json.loads((run / "model" / "model.json").read_text())["num_timesteps"] == 2048
    with pytest.raises(ValueError, match="already holds a run"):
        train("ppo", config, run, progress=False)


def test_ppo_interrupt_then_resume(ppo_run, tmp_path):
    """A real SIGINT: a checkpoint at the next rollout boundary, a clean stop; resumed, the run ends
    bitwise where the same run never interrupted (the module's ``ppo_run``) ends."""
    config, uninterrupted = ppo_run

    class Interrupt(BaseCallback):
        def _on_step(self):
            if self.num_timesteps == 600:
                os.kill(os.getpid(), signal.SIGINT)
            return True

    out = tmp_path / "run"
    train("ppo", config, out, progress=False, callbacks=[Interrupt()])
    assert not (out / "model").exists()
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["step_000000512", "step_000000640"]  # + next boundary
    train("ppo", config, out, resume=True, progress=False)
    assert json.loads((out / "checkpoints" / "step_000001024" / "state.json").read_text())["resumed_from"] == "step_000000640"
    pa, pb = load_file(uninterrupted / "policy.safetensors"), load_file(out / "model" / "policy.safetensors")
    assert pa.keys() == pb.keys() and all(torch.equal(pa[k], pb[k]) for k in pa)
    same = [{k: v for k, v in r.items() if k != "wall_s"} for r in _rows(out)]
    assert same == [{k: v for k, v in r.items() if k != "wall_s"} for r in _rows(uninterrupted.parent)]


def test_ppo_same_seed_same_numbers(ppo_run, tmp_path):
    config, model = ppo_run
    again = train("ppo", config, tmp_path / "again", progress=False)

    def numbers(run):
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in _rows(run)]

    assert numbers(again.parent) == numbers(model.parent)  # the first evaluations after training, and all others
    pa, pb = load_file(model / "policy.safetensors"), load_file(again / "policy.safetensors")
    assert pa.keys() == pb.keys() and all(torch.equal(pa[k], pb[k]) for k in pa)


def test_sac_trains_resumes_and_evaluates(tmp_path):
    config = _tiny("sac", tmp_path)
    model = train("sac", config, tmp_path / "run", progress=False)
    ckpt = model.parent / "checkpoints" / "step_000000400"
    with np.load(ckpt / "arrays.npz", allow_pickle=False) as arrays:
        assert arrays["model.replay_buffer.observations"].shape[:2] == (1000, 2)  # buffer_size / num_envs, farms
    rows = _rows(model.parent)
    res = evaluate(str(model), _val(), [10000, 10001])
    assert _mean_score(res) == pytest.approx(float(rows[-1]["score"]), rel=1e-9)
    train("sac", config, model.parent, total_steps=600, resume=True, progress=False)
    assert [int(r["step"]) for r in _rows(model.parent)] == [0, 200, 400, 600]
    state = json.loads((model.parent / "checkpoints" / "step_000000600" / "state.json").read_text())
    # 600 transitions of 2 farms; without the restored buffer it would be 100
    assert state["trees"]["model"]["~dict"]["replay_buffer"]["~dict"]["pos"] == 300


def test_robust_reward_transform():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.wrappers import RobustReward

    class Const(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (1,))
        action_space = gym.spaces.Box(-1, 1, (1,))

        def reset(self, seed=None, options=None):
            return np.zeros(1, np.float32), {}

        def step(self, action):
            return np.zeros(1, np.float32), -(1e-3) ** 2, False, False, {}  # an error of 0.1 % of farm rated

    env = RobustReward(DummyVecEnv([Const]), scale_pct=0.01)
    env.reset()
    _, r, _, _ = env.step(np.zeros((1, 1), np.float32))
    assert r[0] == pytest.approx(-np.log1p(100.0))


def test_teq_spread_reward_doubles_the_spread_term(tmp_path):
    """teq_spread trains on the env's reward plus its thrust-spread term once more (the score's weight of
    spread at teq_ccl's loads), over the training envs of make_env, whose infos carry the term."""
    from agents.common import make_env
    from agents.train import resolve_args
    from agents.wrappers import SPREAD_INFO_KEY, TEQ_SPREAD_FACTOR

    plain = resolve_args("ppo", _tiny("ppo", tmp_path, name="plain"))
    shaped = resolve_args("ppo", _tiny("ppo", tmp_path, name="shaped", reward_transform="teq_spread"))
    envs = [make_env(args)[0] for args in (plain, shaped)]
    for env in envs:
        env.seed(3)
        env.reset()
    rng = np.random.default_rng(0)
    for _ in range(5):
        action = rng.uniform(-1, 1, (2, 9)).astype(np.float32)
        _, r_env, _, _ = envs[0].step(action)
        _, r_shaped, _, infos = envs[1].step(action)
        spread = np.array([info[SPREAD_INFO_KEY] for info in infos])
        assert np.all(spread < 0)
        np.testing.assert_allclose(r_shaped, r_env + (TEQ_SPREAD_FACTOR - 1.0) * spread, rtol=1e-6)


def test_ppo_ma_trains_and_acts_on_any_layout(tmp_path):
    config = _tiny("ppo-ma", tmp_path, frame_stack=2)
    model = train("ppo-ma", config, tmp_path / "run", progress=False)
    rows = _rows(model.parent)
    assert [int(r["step"]) for r in rows] == [0, 1152, 2304] and rows[-1]["env_steps"] == "256"
    res = evaluate(str(model), _val(), [10000, 10001])
    assert _mean_score(res) == pytest.approx(float(rows[-1]["score"]), rel=1e-9)
    assert policy_info(model)["n_turbines"] is None
    four_by_two = load_scenario("test_easy_4x2", episode_s=40.0, eval_start_s=30.0, signal_start_s=10.0)
    assert np.isfinite(evaluate(str(model), four_by_two, [0])[0].metrics["tracking_rmse_pct"])
    train("ppo-ma", config, model.parent, total_steps=3456, resume=True, progress=False)
    assert int(_rows(model.parent)[-1]["step"]) == 3456


def test_ppo_ma_with_positions_needs_them(tmp_path):
    config = _tiny("ppo-ma", tmp_path, use_positions=True, total_timesteps=1152)
    model = train("ppo-ma", config, tmp_path / "run", progress=False)
    layout = gym.make(ENV_ID, scenario=_short()).unwrapped.obs_layout
    with pytest.raises(ValueError, match="position features"):
        load_policy(model, layout)
    policy = load_policy(model, layout, positions=turbine_positions(_short()))
    action, _ = policy.predict(np.zeros((3, layout.size), np.float32), episode_start=np.ones(3, bool))
    assert action.shape == (3, 9)


@pytest.mark.parametrize("algo", ["ppo", "ppo-ma", "ars", "ars_shares"])
def test_retraining_a_shipped_config_reproduces_its_prefix(algo, tmp_path):
    """The shipped config, trained from its seed for its first rollout and update, gives the recorded network (the
    same code continues to the full budget; CI runs the prefix): to the bit on one machine, within ``PREFIX_ATOL``
    across CPUs, whose torch kernels round differently."""
    from _tiny import PREFIX_ATOL, PREFIX_GOLDEN, prefix_tensors

    with np.load(PREFIX_GOLDEN, allow_pickle=False) as data:
        golden = {k.split("/", 1)[1]: data[k] for k in data.files if k.startswith(algo + "/")}
    now = prefix_tensors(algo, tmp_path)
    assert sorted(now) == sorted(golden)
    for key, value in golden.items():
        np.testing.assert_allclose(now[key], value, rtol=0.0, atol=PREFIX_ATOL, err_msg=key)


def test_retraining_ars_residual_tfb_reproduces_its_first_rollouts():
    """configs/agents/ars_residual_tfb.yaml from its seed, the first rollouts of iteration 1 (its whole first iteration,
    3,328,000 farm steps on teq_tfb, is too long for CI): the starting network (torch's draw of the hidden layer), the
    episode seeds drawn after the 32 directions, the returns of theta + nu d_1 and theta - nu d_1 on the first episode
    of each training scenario (the features, the normalisation, the network, the zero-sum residual on teq_tfb with
    teq_tfb told the demands applied, and the env, whole episodes of 3,000, 3,000 and 7,000 steps) and the features
    they visited, as recorded by ``python tests/_tiny.py prefix ars_residual_tfb``. The values are those of the full
    iteration: the same policies' returns inside the committed config's first iteration (64 policies x 4 episodes per
    scenario in one batch) were equal to the bit, and that iteration's network reproduced the shipped seed-1 run's
    evaluation after it (models/README.md). What this does not run is the update along the best 8 directions."""
    from _tiny import PREFIX_ATOL, PREFIX_GOLDEN, rollout_prefix

    name = "ars_residual_tfb"
    with np.load(PREFIX_GOLDEN, allow_pickle=False) as data:
        golden = {k.split("/", 1)[1]: data[k] for k in data.files if k.startswith(name + "/")}
    now = rollout_prefix(name)
    assert sorted(now) == sorted(golden)
    np.testing.assert_array_equal(now.pop("seeds"), golden.pop("seeds"))
    np.testing.assert_allclose(now.pop("theta"), golden.pop("theta"), rtol=0.0, atol=PREFIX_ATOL)
    for key, value in golden.items():  # float64 sums over whole episodes: torch's rounding across CPUs, relative
        np.testing.assert_allclose(now[key], value, rtol=1e-7, atol=0.0, err_msg=key)


MODELS = Path(__file__).resolve().parent.parent / "models"
SHIPPED_CONFIGS = ["ppo_residual_teq_ccl", "ppo_ma_residual_teq_ccl", "ars_residual_teq_ccl_ff", "ars_residual_teq_tfb",
                   "ars_shares_ccl"]


@pytest.mark.skipif(not (MODELS / "agents.txt").is_file(), reason="no shipped models")
def test_shipped_models_act_as_recorded():
    """The shipped agents (models/agents.txt: one run per configuration) act as they did when they were shipped
    (to 1e-6 of an action: 1-ULP float32 differences between CPUs);
    every configuration has its three training seeds; nothing pickled, under 5 MB."""
    from _tiny import SHIPPED_GOLDEN, shipped_actions

    from apc_env.app.leaderboard import shipped_agents

    assert [s.split("=", 1)[0] for s in shipped_agents()] == SHIPPED_CONFIGS
    for name in SHIPPED_CONFIGS:
        assert len(list((MODELS / name).glob("seed*/model/model.json"))) >= 3, name
    assert sum(p.stat().st_size for p in MODELS.rglob("*") if p.is_file()) < 5e6
    assert not list(MODELS.rglob("*.zip")) and not list(MODELS.rglob("*.pth"))
    golden = np.load(SHIPPED_GOLDEN, allow_pickle=False)
    now = shipped_actions()
    assert sorted(now) == sorted(golden.files)
    for key in golden.files:  # the observations exactly; actions within torch's rounding across CPUs
        np.testing.assert_allclose(now[key], golden[key], rtol=0.0, atol=1e-6 if "/" in key else 0.0, err_msg=key)


@pytest.mark.skipif(not (MODELS / "agents.txt").is_file(), reason="no shipped models")
def test_shipped_models_load_and_act():
    from apc_env.app.leaderboard import shipped_agents
    from apc_env.app.specs import parse_spec

    short = {"episode_s": 40.0, "signal_start_s": 10.0, "eval_start_s": 30.0}
    for spec in shipped_agents():
        ps = parse_spec(spec)
        info = policy_info(ps.path)
        assert info["env_id"] == ENV_ID
        scenarios = ["test_ccl_agc"] + (["test_easy_4x2"] if info["n_turbines"] is None else [])
        for name in scenarios:
            res = evaluate(ps, load_scenario(name, **short), [0])
            assert res[0].policy == ps.name
            assert np.isfinite(res[0].metrics["score"]), (ps.name, name)


# ---------------------------------------------------------------------------- ars

def test_ars_trains_and_acts_on_any_layout(tmp_path):
    config = _tiny("ars", tmp_path)
    model = train("ars", config, tmp_path / "run", progress=False)
    rows = _rows(model.parent)
    assert [int(r["step"]) for r in rows] == [0, 2400, 4800]
    res = evaluate(str(model), _val(), [10000, 10001])  # the loaded model scores as its last evaluation
    assert _mean_score(res) == pytest.approx(float(rows[-1]["score"]), rel=1e-9)
    base = evaluate("teq_ccl_ff", _val(), [10000, 10001])  # the search starts at the baseline: zero output
    assert _mean_score(base) == pytest.approx(float(rows[0]["score"]), rel=1e-12)
    assert policy_info(model)["n_turbines"] is None
    four_by_two = load_scenario("test_easy_4x2", episode_s=40.0, eval_start_s=30.0, signal_start_s=10.0)
    assert np.isfinite(evaluate(str(model), four_by_two, [0])[0].metrics["tracking_rmse_pct"])


def test_residual_on_any_baseline_by_name():
    """``residual_<name>`` takes any non-privileged baseline of the registry, not only the listed ones."""
    from agents.wrappers import ACTION_MODES, check_action_mode
    from baselines import BASELINES

    for name, cls in BASELINES.items():
        if not getattr(cls, "privileged", False):
            assert check_action_mode(f"residual_{name}") == name
    assert check_action_mode("residual_teq_ccl_ff") == ACTION_MODES["residual_teq_ccl_ff"]
    assert check_action_mode("zero_sum_residual_teq_tfb") == "teq_tfb"
    with pytest.raises(ValueError, match="privileged"):
        check_action_mode("zero_sum_residual_search")


class _ZeroLogits:
    """Zero logits in the env's shares_ccl mode: the uniform split of the set point plus the CCL correction."""

    name = "zero_logits"
    env_kwargs = {"action_mode": "shares_ccl"}

    def __init__(self, layout):
        self.n = layout.n_turbines

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(obs), self.n), np.float32), None


def test_ars_on_the_env_shares_mode_is_evaluated_in_it(tmp_path):
    """An agent of the env's shares_ccl mode trains, evaluates and loads in that mode through the one
    evaluation path: its first evaluation is zero logits' (the network starts at zero), the loaded model
    carries the env keywords, and the CLI's spec builds its env in that mode."""
    from apc_env.app.specs import parse_spec

    config = _tiny("ars", tmp_path, env_action_mode="shares_ccl", action_mode="absolute", net_arch=[],
                   final_model="best_validation", step_size=0.2)
    model = train("ars", config, tmp_path / "run", progress=False)
    rows = _rows(model.parent)
    zero = evaluate(_ZeroLogits, _val(), [10000, 10001])
    assert _mean_score(zero) == pytest.approx(float(rows[0]["score"]), rel=1e-12)
    scores = [float(r["score"]) for r in rows]
    assert len(set(scores)) == len(scores)  # it moved
    res = evaluate(str(model), _val(), [10000, 10001])  # by path: the env is made in shares_ccl
    assert _mean_score(res) == pytest.approx(max(scores), rel=1e-9)  # final_model: the best evaluation's network
    best = json.loads((model.parent / "best_model" / "best.json").read_text())
    assert best["score"] == max(scores) and best["step"] == int(rows[scores.index(max(scores))]["step"])
    assert policy_info(model)["env_kwargs"] == {"version": 1, "action_mode": "shares_ccl"}
    assert parse_spec(str(model)).env_kwargs == {"version": 1, "action_mode": "shares_ccl"}
    layout = gym.make(ENV_ID, scenario=_val()).unwrapped.obs_layout
    assert load_policy(model, layout).env_kwargs == {"version": 1, "action_mode": "shares_ccl"}
    demand = evaluate(load_policy(model, layout), _val(), [10000, 10001], env_kwargs={"action_mode": "demand"})
    assert _mean_score(demand) != pytest.approx(_mean_score(res), rel=1e-6)  # the mode matters


def test_ars_batched_network_equals_each_parameter_vector():
    from agents.ars import SharedNetwork

    torch.manual_seed(0)
    net = SharedNetwork(gym.spaces.Box(-1, 1, (5,)), [4, 3])
    thetas = torch.randn(3, net.n_params)
    x = torch.randn(3, 7, 5)
    together = net.forward_many(x, thetas)
    for p in range(3):
        net.set_flat(thetas[p])
        torch.testing.assert_close(net.forward(x[p]), together[p], rtol=0, atol=0)
        torch.testing.assert_close(net.flat(), thetas[p])


def test_ars_update_climbs_a_known_return(tmp_path, monkeypatch):
    """The V2-t update on a synthetic return -|theta - target|^2 (no env) moves towards the target, and the
    per-episode standardisation makes an episode's offset (how hard its wind and demand are) irrelevant."""
    import agents.ars as ars
    from agents.config import load_config

    _, args = load_config(_tiny("ars", tmp_path, n_directions=8, top_directions=4, net_arch=[]), ars.Args)
    target = None

    def search(offset: float) -> tuple[list[float], torch.Tensor]:
        nonlocal target
        trainer = ars.Trainer(args)
        target = torch.linspace(-0.2, 0.2, trainer.network.n_params, dtype=torch.float32)

        def episodes(part, theta, seeds):
            r = -((theta - target) ** 2).sum(dim=1).double().numpy()
            return r[:, None] + offset * np.arange(len(seeds))[None]

        monkeypatch.setattr(trainer, "_episodes", episodes)
        distance = [float((trainer.network.flat() - target).norm())]
        for _ in range(30):
            trainer.iterate()
            distance.append(float((trainer.network.flat() - target).norm()))
        return distance, trainer.network.flat()

    distance, theta = search(0.0)
    assert distance[-1] < 0.5 * distance[0]
    _, shifted = search(1000.0)
    torch.testing.assert_close(shifted, theta, rtol=0, atol=1e-6)


def test_ars_linear_step_schedule_decays_over_the_run(tmp_path, monkeypatch):
    """step_schedule linear: iteration k of K steps step_size (1 - k / K), so the update's norm shrinks as the step
    does (the same returns every iteration); constant is the earlier configs' (the key is optional) and an unknown
    schedule is refused by name."""
    import dataclasses

    import agents.ars as ars
    from agents.config import load_config

    _, args = load_config(_tiny("ars", tmp_path, total_timesteps=4 * 2400, net_arch=[], step_size=0.02,
                                step_schedule="linear"), ars.Args)
    trainer = ars.Trainer(args)
    assert trainer.run_iterations == 4
    monkeypatch.setattr(trainer, "_episodes", lambda part, theta, seeds: -((theta - 0.1) ** 2).sum(dim=1).double().numpy()
                        [:, None] + np.zeros(len(seeds))[None])
    steps, norms = [], []
    for _ in range(4):
        steps.append(trainer.step_size())
        norms.append(trainer.iterate()["step_norm"])
    np.testing.assert_allclose(steps, [0.02, 0.015, 0.01, 0.005])
    assert norms[0] > norms[1] > norms[2] > norms[3] > 0
    _, constant = load_config(_tiny("ars", tmp_path, name="constant"), ars.Args)
    assert constant.step_schedule == "constant"
    with pytest.raises(ValueError, match="step_schedule"):
        dataclasses.replace(constant, step_schedule="cosine").validate()


def test_a_loaded_agent_acts_on_one_torch_thread_and_gives_the_callers_count_back():
    """Threads gain nothing on a policy's small batches and cost 17x beside other work (docs/speed.md)."""
    from apc_env.envs.observation import ObservationLayout

    layout = ObservationLayout(n_turbines=9)
    policy = load_policy(MODELS / "ars_shares_ccl" / "seed1" / "model", layout)
    seen = []
    inner = policy._network

    def spy(*args):
        seen.append(torch.get_num_threads())
        return inner(*args)

    policy._network = spy
    saved = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        obs = np.zeros((3, layout.size), dtype=np.float32)
        policy.predict(obs)
        assert seen == [1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(saved)
