"""Training checkpoints for an exact resume, as tensors, arrays and JSON: nothing in them is unpickled.

::

    checkpoints/step_000123456/
      model/                   the model folder (agents.modelfile): network, config, statistics
      optimizers.safetensors   every optimizer's tensors, torch variables (SAC's log_ent_coef), torch's RNG
      arrays.npz               the numpy side: envs and wrappers, SB3's last observations and replay
                               buffer, numpy's generators (read with allow_pickle=False)
      state.json               step, optimizer settings, Python's RNG, and the JSON trees that say where
                               each array belongs (written last: it marks the checkpoint complete)

A checkpoint is written at a rollout boundary and holds everything a run continues from:
the SB3 algorithm's counters, last observations and episode starts; every optimizer and
torch variable (found through SB3's ``_get_torch_save_params``, so any SB3 algorithm is
covered); the whole VecEnv chain, each wrapper's state and, at the bottom, the envs'
episodes mid-way (:mod:`apc_env.envs.state`); the Python, numpy, torch and action-space
generators. Restored onto a model built afresh from the run's config, training continues
bitwise as if it had never stopped (``tests/test_resume.py``).

A VecEnv layer must be stateless or say what its state is: SB3's ``VecNormalize`` and
``VecMonitor`` are known here; every other layer has ``state_dict()`` /
``load_state_dict()``. A layer with neither is a ``TypeError`` (an exact resume would be
impossible), so a new wrapper (frame stacking, say) cannot silently break resumes.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor, VecNormalize

from apc_env.envs.state import array_keys, core_dataclasses, from_tree, to_tree

from .loading import build_network
from .modelfile import MODEL_DIR, ModelFolder, load_tensors_into, read_model, save_model
from .normalization import read_stats
from .safefiles import ModelFileError, check_entries, read_arrays, read_json, read_tensors, write_json, write_tensors

FORMAT = "apc-bench checkpoint"
FORMAT_VERSION = 1
STATE_FILE = "state.json"
TENSOR_FILE = "optimizers.safetensors"
ARRAY_FILE = "arrays.npz"
FILES = (MODEL_DIR, TENSOR_FILE, ARRAY_FILE, STATE_FILE)
STATE_KEYS = ("format", "format_version", "algo", "step", "seed", "wall_s", "resumed_from", "torch", "trees")
TREES = ("model", "env", "rng")

SB3_STATE = ("num_timesteps", "_n_updates", "_episode_num", "_current_progress_remaining",
             "_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer", "ep_success_buffer")
"""The SB3 algorithm attributes a rollout boundary depends on (besides tensors and the envs)."""
REPLAY_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
"""An off-policy algorithm's replay buffer: these arrays, ``pos`` and ``full``."""


# ---------------------------------------------------------------------------- the pieces

def _attr(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def model_state(model: Any) -> dict[str, Any]:
    """The SB3 algorithm's counters, last observations, episode buffers and replay buffer."""
    state = {name: getattr(model, name) for name in SB3_STATE}
    lstm = getattr(model, "_last_lstm_states", None)
    if lstm is not None:  # sb3-contrib's RecurrentPPO: the actor's and critic's (h, c) at the boundary
        state["lstm_states"] = {f"{part}_{k}": getattr(lstm, part)[i].detach().cpu().numpy().copy()
                                for part in ("pi", "vf") for i, k in enumerate(("h", "c"))}
    rb = getattr(model, "replay_buffer", None)
    if rb is not None:
        state["replay_buffer"] = {"pos": int(rb.pos), "full": bool(rb.full),
                                  **{k: getattr(rb, k) for k in REPLAY_ARRAYS if getattr(rb, k, None) is not None}}
    return state


def set_model_state(model: Any, state: dict[str, Any]) -> None:
    for name in SB3_STATE:
        setattr(model, name, state[name])
    if "lstm_states" in state:
        import torch

        lstm, saved = model._last_lstm_states, state["lstm_states"]
        parts = {part: tuple(torch.as_tensor(saved[f"{part}_{k}"], dtype=getattr(lstm, part)[0].dtype)
                             for k in ("h", "c")) for part in ("pi", "vf")}
        model._last_lstm_states = type(lstm)(**parts)
    if "replay_buffer" in state:
        rb, saved = model.replay_buffer, state["replay_buffer"]
        for key, value in saved.items():
            if key in ("pos", "full"):
                continue
            if np.shape(value) != np.shape(getattr(rb, key)):
                raise ModelFileError(f"checkpoint: replay buffer {key} has shape {np.shape(value)}, "
                                     f"the model's {np.shape(getattr(rb, key))}")
            getattr(rb, key)[...] = value
        rb.pos, rb.full = int(saved["pos"]), bool(saved["full"])


def env_chain(env: VecEnv) -> list[VecEnv]:
    """The VecEnv layers from the outermost wrapper down to the base env."""
    chain = [env]
    while isinstance(chain[-1], VecEnvWrapper):
        chain.append(chain[-1].venv)
    return chain


def _rms(rms: Any) -> dict[str, Any]:
    return {"mean": rms.mean, "var": rms.var, "count": float(rms.count)}


def layer_state(layer: VecEnv) -> dict[str, Any]:
    """What one VecEnv layer carries from step to step (see the module docstring)."""
    if isinstance(layer, VecNormalize):
        return {"obs_rms": _rms(layer.obs_rms), "ret_rms": _rms(layer.ret_rms), "returns": layer.returns,
                "old_obs": getattr(layer, "old_obs", None), "old_reward": layer.old_reward}
    if isinstance(layer, VecMonitor):
        return {"episode_returns": layer.episode_returns, "episode_lengths": layer.episode_lengths,
                "episode_count": layer.episode_count}
    if hasattr(layer, "state_dict"):
        return layer.state_dict()
    raise TypeError(f"{type(layer).__name__} has no state_dict(): a checkpoint could not resume it exactly")


def set_layer_state(layer: VecEnv, state: dict[str, Any]) -> None:
    if isinstance(layer, VecNormalize):
        for name in ("obs_rms", "ret_rms"):
            rms = getattr(layer, name)
            rms.mean, rms.var, rms.count = state[name]["mean"], state[name]["var"], state[name]["count"]
        layer.returns, layer.old_obs, layer.old_reward = state["returns"], state["old_obs"], state["old_reward"]
    elif isinstance(layer, VecMonitor):
        layer.episode_returns, layer.episode_lengths = state["episode_returns"], state["episode_lengths"]
        layer.episode_count = state["episode_count"]
    else:
        layer.load_state_dict(state)


def rng_state(model: Any) -> dict[str, Any]:
    """Python's and numpy's global generators and the action space's (torch's goes with the tensors)."""
    return {"python": random.getstate(), "numpy": np.random.get_state(legacy=False),
            "action_space": model.action_space.np_random}


def set_rng_state(model: Any, state: dict[str, Any]) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    np.random.set_state(state["numpy"])
    model.action_space.np_random.bit_generator.state = state["action_space"].bit_generator.state


def torch_state(model: Any, tensors: dict[str, Any]) -> dict[str, Any]:
    """Optimizers, other modules and torch variables of an SB3 algorithm (not its policy: that is the
    model folder), and torch's RNG: tensors into ``tensors``, the rest as JSON."""
    import torch

    names, variables = model._get_torch_save_params()
    desc: dict[str, Any] = {"optimizers": {}, "modules": {}, "variables": list(variables)}
    for name in names:
        obj = _attr(model, name)
        if name == "policy":
            continue
        if isinstance(obj, torch.optim.Optimizer):
            desc["optimizers"][name] = _flatten_optimizer(name, obj.state_dict(), tensors)
        else:
            keys = []
            for key, value in obj.state_dict().items():
                tensors[f"{name}/{key}"] = value
                keys.append(key)
            desc["modules"][name] = keys
    for name in variables:
        tensors[f"variable/{name}"] = _attr(model, name)
    tensors["rng/torch"] = torch.get_rng_state()
    return desc


def _flatten_optimizer(name: str, saved: dict[str, Any], tensors: dict[str, Any]) -> dict[str, Any]:
    import torch

    state: dict[str, dict[str, Any]] = {}
    for index, entries in saved["state"].items():
        state[str(index)] = {}
        for key, value in entries.items():
            if torch.is_tensor(value):
                tensors[f"{name}/state/{index}/{key}"] = value
                state[str(index)][key] = {"tensor": f"{name}/state/{index}/{key}"}
            else:
                state[str(index)][key] = {"value": value}
    return {"state": state, "param_groups": saved["param_groups"]}


def _tensor_keys(desc: Any, where: Path) -> set[str]:
    """The tensors a checkpoint's ``torch`` entry refers to (ModelFileError if it is malformed)."""
    try:
        keys = {"rng/torch"} | {f"variable/{n}" for n in desc["variables"]}
        for name, module_keys in desc["modules"].items():
            keys |= {f"{name}/{k}" for k in module_keys}
        for opt in desc["optimizers"].values():
            for entries in opt["state"].values():
                keys |= {e["tensor"] for e in entries.values() if "tensor" in e}
        if set(desc) != {"optimizers", "modules", "variables"} or not all(isinstance(k, str) for k in keys):
            raise TypeError
        return keys
    except (TypeError, KeyError, AttributeError):
        raise ModelFileError(f"{where}: a malformed 'torch' entry") from None


def set_torch_state(model: Any, desc: dict[str, Any], tensors: dict[str, Any]) -> None:
    import torch

    names, variables = model._get_torch_save_params()
    expected = {n for n in names if n != "policy"}
    saved = set(desc["optimizers"]) | set(desc["modules"])
    if saved != expected or list(desc["variables"]) != list(variables):
        raise ModelFileError(f"checkpoint: optimizers and variables {sorted(saved)}, {desc['variables']} do not fit "
                             f"the algorithm's {sorted(expected)}, {list(variables)}")
    for name, flat in desc["optimizers"].items():
        _restore_optimizer(name, _attr(model, name), flat, tensors)
    for name, keys in desc["modules"].items():
        _attr(model, name).load_state_dict({k: tensors[f"{name}/{k}"] for k in keys})
    with torch.no_grad():
        for name in variables:
            target = _attr(model, name)
            value = tensors[f"variable/{name}"]
            if value.shape != target.shape:
                raise ModelFileError(f"checkpoint: variable {name} has shape {tuple(value.shape)}, "
                                     f"the model's {tuple(target.shape)}")
            target.copy_(value)
    torch.set_rng_state(tensors["rng/torch"])


def _restore_optimizer(name: str, opt: Any, flat: dict[str, Any], tensors: dict[str, Any]) -> None:
    fresh = opt.state_dict()["param_groups"]
    groups = flat["param_groups"]
    if len(groups) != len(fresh) or any(set(g) != set(f) or g["params"] != f["params"] for g, f in zip(groups, fresh)):
        raise ModelFileError(f"checkpoint: the {name} settings do not fit the algorithm's optimizer")
    groups = [{k: tuple(v) if isinstance(f[k], tuple) else v for k, v in g.items()} for g, f in zip(groups, fresh)]
    state = {int(i): {k: tensors[e["tensor"]] if "tensor" in e else e["value"] for k, e in entries.items()}
             for i, entries in flat["state"].items()}
    opt.load_state_dict({"state": state, "param_groups": groups})


# ---------------------------------------------------------------------------- save, read, restore

@dataclass
class Checkpoint:
    """A checked checkpoint folder, its arrays and tensors read (nothing applied yet)."""

    path: Path
    state: dict[str, Any]
    arrays: dict[str, np.ndarray]
    tensors: dict[str, Any]
    model: ModelFolder
    policy: dict[str, Any]
    """the network's tensors (``model/policy.safetensors``)"""

    @property
    def step(self) -> int:
        return int(self.state["step"])


def save(path: Path, model: Any, algo: str, args: Any, info: dict[str, Any]) -> None:
    """Write a checkpoint of ``model`` (an SB3 algorithm with its env) into the folder ``path``.

    ``info``: ``step``, ``seed``, ``wall_s``, ``resumed_from`` (bookkeeping of the run).
    """
    env = model.get_env()
    save_model(path / MODEL_DIR, algo, args, model.policy, model.observation_space.shape, model.action_space.shape,
               model.get_vec_normalize_env(), int(model.num_timesteps))
    arrays: dict[str, np.ndarray] = {}
    chain = [{"layer": type(layer).__name__, "state": layer_state(layer)} for layer in env_chain(env)]
    trees = {"model": to_tree(model_state(model), arrays, "model"), "env": to_tree(chain, arrays, "env"),
             "rng": to_tree(rng_state(model), arrays, "rng")}
    tensors: dict[str, Any] = {}
    desc = torch_state(model, tensors)
    np.savez(path / ARRAY_FILE, **arrays)
    write_tensors(path / TENSOR_FILE, tensors)
    write_json(path / STATE_FILE, {"format": FORMAT, "format_version": FORMAT_VERSION, "algo": algo,
                                   **{k: info[k] for k in ("step", "seed", "wall_s", "resumed_from")},
                                   "torch": desc, "trees": trees})


def save_plain(path: Path, algo: str, info: dict[str, Any], state: dict[str, Any]) -> None:
    """The rest of a checkpoint of a trainer without an SB3 model (:mod:`agents.ars`), whose model folder
    is already in ``path``: its ``state`` (arrays, numbers, generators) as the ``model`` tree, no env
    state (its episodes start afresh at every boundary), torch's RNG, Python's and numpy's global ones."""
    import torch

    arrays: dict[str, np.ndarray] = {}
    trees = {"model": to_tree(state, arrays, "model"), "env": to_tree([], arrays, "env"),
             "rng": to_tree({"python": random.getstate(), "numpy": np.random.get_state(legacy=False)}, arrays, "rng")}
    np.savez(path / ARRAY_FILE, **arrays)
    write_tensors(path / TENSOR_FILE, {"rng/torch": torch.get_rng_state()})
    write_json(path / STATE_FILE, {"format": FORMAT, "format_version": FORMAT_VERSION, "algo": algo,
                                   **{k: info[k] for k in ("step", "seed", "wall_s", "resumed_from")},
                                   "torch": {"optimizers": {}, "modules": {}, "variables": []}, "trees": trees})


def plain_state(ckpt: Checkpoint, template: dict[str, Any]) -> dict[str, Any]:
    """The state :func:`save_plain` wrote, rebuilt on ``template`` (its generators set in place); the
    global generators and torch's restored. ModelFileError when it does not fit."""
    import torch

    trees, where = ckpt.state["trees"], ckpt.path / STATE_FILE
    try:
        state = from_tree(trees["model"], ckpt.arrays, template, "model")
        rng = from_tree(trees["rng"], ckpt.arrays, {"python": random.getstate(),
                                                    "numpy": np.random.get_state(legacy=False)}, "rng")
    except (ValueError, KeyError, TypeError) as err:
        raise ModelFileError(f"{where}: does not fit the run ({err})") from None
    version, internal, gauss = rng["python"]
    random.setstate((version, tuple(internal), gauss))
    np.random.set_state(rng["numpy"])
    torch.set_rng_state(ckpt.tensors["rng/torch"])
    return state


def read(path: str | Path) -> Checkpoint:
    """Check a checkpoint folder and read it (ModelFileError naming the file for anything it should not hold)."""
    path = Path(path)
    if (path / "model.zip").exists():
        raise ModelFileError(f"{path}: a checkpoint of apc-bench 0.1 (an SB3 model.zip, which can carry pickled code) "
                             f"cannot be resumed; convert its model once if you trust it (apc-bench convert-model "
                             f"{path / 'model.zip'} --out DIR) or start a new run")
    check_entries(path, (p.name for p in path.iterdir()), FILES, "file")
    state = read_json(path / STATE_FILE, STATE_KEYS)
    where = path / STATE_FILE
    if state["format"] != FORMAT or state["format_version"] != FORMAT_VERSION:
        raise ModelFileError(f"{where}: format {state['format']!r} version {state['format_version']!r}; "
                             f"this apc-bench reads {FORMAT!r} version {FORMAT_VERSION}")
    step = state["step"]
    if isinstance(step, bool) or not isinstance(step, int) or step < 0:
        raise ModelFileError(f"{where}: step must be a non-negative integer, got {step!r}")
    trees = state["trees"]
    if not isinstance(trees, dict):
        raise ModelFileError(f"{where}: trees must be an object")
    check_entries(where, trees, TREES, "tree")
    try:
        keys = set().union(*(array_keys(trees[t], t) for t in TREES))
    except ValueError as err:
        raise ModelFileError(f"{where}: {err}") from None
    arrays = read_arrays(path / ARRAY_FILE, keys)
    tensors = read_tensors(path / TENSOR_FILE, _tensor_keys(state["torch"], where))
    model = read_model(path / MODEL_DIR)
    if model.algo != state["algo"] or model.num_timesteps != step:
        raise ModelFileError(f"{where}: algo {state['algo']!r} at step {step}, but its model is "
                             f"{model.algo!r} at step {model.num_timesteps}")
    policy = read_tensors(model.policy_file)
    load_tensors_into(build_network(model), policy, model.policy_file)  # the tensors fit the config's network
    if model.norm_file is not None:
        read_stats(model.norm_file)
    return Checkpoint(path, state, arrays, tensors, model, policy)


def restore(ckpt: Checkpoint, model: Any) -> None:
    """Put a checkpoint's state into ``model``, an SB3 algorithm built afresh from the run's config.

    Order: the network, optimizers and variables; the algorithm's counters and buffers; the
    VecEnv chain (its base env is reset once first, so that every piece of state exists to
    be replaced); the generators last.
    """
    load_tensors_into(model.policy, ckpt.policy, ckpt.model.policy_file)
    set_torch_state(model, ckpt.state["torch"], ckpt.tensors)
    trees, where = ckpt.state["trees"], ckpt.path / STATE_FILE
    try:
        set_model_state(model, from_tree(trees["model"], ckpt.arrays, model_state(model), "model"))
        chain = env_chain(model.get_env())
        entries = [entry["~dict"] for entry in trees["env"]["~list"]]
        names = [entry["layer"] for entry in entries]
        if names != [type(layer).__name__ for layer in chain]:
            raise ModelFileError(f"{where}: saved env layers {names} do not fit the run's "
                                 f"{[type(layer).__name__ for layer in chain]}")
        chain[-1].reset()
        classes = core_dataclasses()  # for state the core builds on demand (None in a fresh env)
        for i, (layer, entry) in enumerate(zip(chain, entries)):
            set_layer_state(layer, from_tree(entry["state"], ckpt.arrays, layer_state(layer), f"env[{i}]", classes))
        set_rng_state(model, from_tree(trees["rng"], ckpt.arrays, rng_state(model), "rng"))
    except (ValueError, KeyError, TypeError) as err:
        if isinstance(err, ModelFileError):
            raise
        raise ModelFileError(f"{where}: does not fit the run ({err})") from None
