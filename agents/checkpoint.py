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

A checkpoint may come from elsewhere (a shared run folder), so it is checked whole before a
resume starts any work: :func:`read` checks every file, size and value it can alone (the
limits of :mod:`agents.limits`, the optimizers' settings, the generators, the tensors and
arrays finite, the replay buffer bounded by the run's config), and :func:`restore` the rest
against the run's live objects, then takes the resumed run's first step once and undoes it;
every refusal is one :class:`~agents.safefiles.ModelFileError` line, before ``resuming
...`` is printed. ``docs/model_format.md`` lists the checks.

A VecEnv layer must be stateless or say what its state is: SB3's ``VecNormalize`` and
``VecMonitor`` are known here; every other layer has ``state_dict()`` /
``load_state_dict()``. A layer with neither is a ``TypeError`` (an exact resume would be
impossible), so a new wrapper (frame stacking, say) cannot silently break resumes.
"""

from __future__ import annotations

import math
import random
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor, VecNormalize

from apc_env.envs.state import array_keys, core_dataclasses, from_tree, to_tree
from apc_env.safeio import excerpt

from . import limits
from .config import to_dict
from .loading import build_network
from .modelfile import MODEL_DIR, NORM_FILE, ModelFolder, load_tensors_into, read_model, read_policy_tensors, save_model
from .normalization import read_stats
from .safefiles import (ModelFileError, check_entries, entries, member, quoted, read_arrays, read_json, read_tensors,
                        write_json, write_tensors)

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


def _fits(value: Any, current: Any, where: str) -> Any:
    """``value``, refused (ValueError) unless it is what ``current`` is: an array of its shape and dtype, a
    number where it holds a number (finite, of its kind), a bool where it holds a bool."""
    if isinstance(current, np.ndarray):
        scalar = current.shape == () and isinstance(value, (int, float, np.generic)) and not isinstance(value, bool)
        if scalar:  # a 0-d statistic the run keeps as a numpy scalar once it has been updated
            value = np.asarray(value)
        if (not isinstance(value, np.ndarray) or value.shape != current.shape
                or (value.dtype != current.dtype and not (scalar and value.dtype.kind == current.dtype.kind))):
            got = f"{value.dtype} {value.shape}" if isinstance(value, np.ndarray) else type(value).__name__
            raise ValueError(f"{where} is {excerpt(got, 60)}, the run's {current.dtype} {current.shape}")
        return value
    elif isinstance(current, (bool, np.bool_)):
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{where} is {excerpt(value, 30)}, not true or false")
    elif isinstance(current, (int, float, np.integer, np.floating)):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ValueError(f"{where} is {excerpt(value, 30)}, not a number")
        if isinstance(current, (int, np.integer)) and not isinstance(value, (int, np.integer)):
            raise ValueError(f"{where} is {excerpt(value, 30)}, not an integer")
        if not math.isfinite(float(value)) or (isinstance(value, (int, np.integer)) and abs(int(value)) > 2**62):
            raise ValueError(f"{where} is {excerpt(value, 30)}, out of range")
    return value


def set_model_state(model: Any, state: dict[str, Any]) -> None:
    current = model_state(model)
    for name in SB3_STATE:
        _fits(state[name], current[name], f"model.{name}")
    rows = (model.n_envs, *model.observation_space.shape)
    for name in ("_last_obs", "_last_original_obs"):  # None in a model that has not started learning
        value = state[name]
        if (value is not None or name == "_last_obs") and (
                not isinstance(value, np.ndarray) or value.shape != rows or value.dtype.kind != "f"):
            got = f"{value.dtype} {value.shape}" if isinstance(value, np.ndarray) else type(value).__name__
            raise ValueError(f"model.{name} is {excerpt(got, 60)}, the run's observations are {rows}")
    starts = state["_last_episode_starts"]
    if not isinstance(starts, np.ndarray) or starts.shape != (model.n_envs,) or starts.dtype != bool:
        raise ValueError(f"model._last_episode_starts is not {model.n_envs} bools")
    for name in SB3_STATE:
        setattr(model, name, state[name])
    if "lstm_states" in state:
        import torch

        lstm, saved = model._last_lstm_states, state["lstm_states"]
        for key, value in current["lstm_states"].items():
            _fits(saved[key], value, f"model.lstm_states.{key}")
        parts = {part: tuple(torch.as_tensor(saved[f"{part}_{k}"], dtype=getattr(lstm, part)[0].dtype)
                             for k in ("h", "c")) for part in ("pi", "vf")}
        model._last_lstm_states = type(lstm)(**parts)
    if "replay_buffer" in state:
        rb, saved = model.replay_buffer, state["replay_buffer"]
        for key, value in saved.items():
            if key in ("pos", "full"):
                continue
            getattr(rb, key)[...] = _fits(value, getattr(rb, key), f"model.replay_buffer.{key}")
        pos, full = _fits(saved["pos"], 0, "model.replay_buffer.pos"), _fits(saved["full"], False, "model.replay_buffer.full")
        if not 0 <= pos < rb.buffer_size:
            raise ValueError(f"model.replay_buffer.pos is {pos}, outside the buffer's {rb.buffer_size} rows")
        rb.pos, rb.full = int(pos), bool(full)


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
    """Put one layer's state back; ValueError if it does not fit the layer (shapes, dtypes, ranges)."""
    current = layer_state(layer)
    if isinstance(layer, VecNormalize):
        for name in ("obs_rms", "ret_rms"):
            rms, saved = getattr(layer, name), state[name]
            for key in ("mean", "var", "count"):
                _fits(saved[key], current[name][key], f"{name}.{key}")
            if (np.asarray(saved["var"]) < 0).any() or saved["count"] < 0:
                raise ValueError(f"{name}: a negative variance or count")
            rms.mean, rms.var, rms.count = saved["mean"], saved["var"], saved["count"]
        n = layer.num_envs
        shapes = {"returns": (n,), "old_reward": (n,), "old_obs": (n, *layer.observation_space.shape)}
        for key, shape in shapes.items():  # a fresh wrapper holds placeholders: compare with the env's sizes
            value = state[key]
            if key == "old_obs" and value is None:
                continue
            if not isinstance(value, np.ndarray) or value.shape != shape or value.dtype.kind != "f":
                got = f"{value.dtype} {value.shape}" if isinstance(value, np.ndarray) else type(value).__name__
                raise ValueError(f"{key} is {excerpt(got, 60)}, the run's {shape} floats")
        layer.returns, layer.old_obs, layer.old_reward = state["returns"], state["old_obs"], state["old_reward"]
    elif isinstance(layer, VecMonitor):
        for key in ("episode_returns", "episode_lengths", "episode_count"):
            _fits(state[key], current[key], key)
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


_OPTIMIZER_RANGES = {"lr": (0.0, 1.0), "eps": (0.0, 1.0), "weight_decay": (0.0, 1.0)}
"""Settings of a saved optimizer and the range each must lie in (low exclusive for lr and eps)."""


def _setting(name: str, key: str, value: Any, where: Path) -> None:
    """One optimizer setting: a bool, None, a finite number (in its range) or, for ``betas``, two in [0, 1)."""
    bad = None
    if key == "params":
        if not isinstance(value, list) or not all(type(v) is int and v >= 0 for v in value):
            bad = "a list of parameter indices"
    elif key == "betas":
        if not (isinstance(value, list) and len(value) == 2
                and all(type(v) in (int, float) and 0 <= v < 1 for v in value)):
            bad = "two numbers in [0, 1)"
    elif key in _OPTIMIZER_RANGES:
        low, high = _OPTIMIZER_RANGES[key]
        ok = type(value) in (int, float) and (low <= value <= high if key == "weight_decay" else low < value <= high)
        if not ok:
            bad = f"a number in {'[' if key == 'weight_decay' else '('}{low:g}, {high:g}]"
    elif not (value is None or type(value) is bool or (type(value) in (int, float) and abs(value) < 1e12)):
        bad = "true, false, null or a number"
    if bad is not None:
        raise ModelFileError(f"{where}: optimizer {quoted(name)}: {key} is {quoted(value, 30)}, expected {bad}")


def check_torch_entry(desc: Any, where: Path) -> set[str]:
    """The tensors a checkpoint's ``torch`` entry refers to, the entry checked (ModelFileError naming the
    setting): optimizers (settings in range: a learning rate in (0, 1], ...), modules and variables."""
    try:
        if not isinstance(desc, dict) or set(desc) != {"optimizers", "modules", "variables"}:
            raise TypeError
        if not all(isinstance(n, str) for n in desc["variables"]):
            raise TypeError
        keys = {"rng/torch"} | {f"variable/{n}" for n in desc["variables"]}
        for name, module_keys in desc["modules"].items():
            if not all(isinstance(k, str) for k in module_keys):
                raise TypeError
            keys |= {f"{name}/{k}" for k in module_keys}
        for name, opt in desc["optimizers"].items():
            if set(opt) != {"state", "param_groups"} or not isinstance(opt["param_groups"], list):
                raise TypeError
            for group in opt["param_groups"]:
                for key, value in group.items():
                    _setting(name, key, value, where)
            for entries_ in opt["state"].values():
                for key, e in entries_.items():
                    if not isinstance(e, dict) or len(e) != 1 or not ({"tensor", "value"} & set(e)):
                        raise TypeError
                    if "tensor" in e:
                        if not isinstance(e["tensor"], str):
                            raise TypeError
                        keys.add(e["tensor"])
                    else:
                        _setting(name, key, e["value"], where)
        return keys
    except (TypeError, KeyError, AttributeError):
        raise ModelFileError(f"{where}: a malformed 'torch' entry") from None


def set_torch_state(model: Any, desc: dict[str, Any], tensors: dict[str, Any], where: Any = "checkpoint") -> None:
    import torch

    names, variables = model._get_torch_save_params()
    expected = {n for n in names if n != "policy"}
    saved = set(desc["optimizers"]) | set(desc["modules"])
    if saved != expected or list(desc["variables"]) != list(variables):
        raise ModelFileError(f"{where}: optimizers and variables {excerpt(sorted(saved), 80)}, "
                             f"{excerpt(desc['variables'], 40)} do not fit the algorithm's {sorted(expected)}, "
                             f"{list(variables)}")
    for name, flat in desc["optimizers"].items():
        _restore_optimizer(name, _attr(model, name), flat, tensors, where)
    for name, keys in desc["modules"].items():
        _attr(model, name).load_state_dict({k: tensors[f"{name}/{k}"] for k in keys})
    with torch.no_grad():
        for name in variables:
            target = _attr(model, name)
            value = tensors[f"variable/{name}"]
            if value.shape != target.shape:
                raise ModelFileError(f"{where}: variable {name} has shape {tuple(value.shape)}, "
                                     f"the model's {tuple(target.shape)}")
            target.copy_(value)
    torch.set_rng_state(tensors["rng/torch"])


def _optimizer_state(name: str, opt: Any, flat: dict[str, Any], tensors: dict[str, Any],
                     where: Any = "checkpoint") -> dict[str, Any]:
    """The state_dict ``flat`` describes for the optimizer ``opt``, refused (ModelFileError) unless it fits it:
    the same settings (checked for range by :func:`check_torch_entry`), a state tensor of each parameter's
    shape and dtype (a step count a scalar)."""
    fresh = opt.state_dict()["param_groups"]
    groups = flat["param_groups"]
    if len(groups) != len(fresh) or any(set(g) != set(f) or g["params"] != f["params"] for g, f in zip(groups, fresh)):
        raise ModelFileError(f"{where}: the {quoted(name)} settings do not fit the algorithm's optimizer")
    params = [p for group in opt.param_groups for p in group["params"]]
    ids = [i for group in fresh for i in group["params"]]
    index = dict(zip(ids, params))
    state = {}
    for i, entries in flat["state"].items():
        if not i.isdigit() or int(i) not in index:
            raise ModelFileError(f"{where}: {quoted(name)} has state for a parameter {quoted(i)} it does not have")
        param, out = index[int(i)], {}
        for key, e in entries.items():
            value = tensors[e["tensor"]] if "tensor" in e else e["value"]
            if "tensor" in e:
                want = () if key == "step" else tuple(param.shape)
                if tuple(value.shape) != want or (key != "step" and value.dtype != param.dtype):
                    raise ModelFileError(f"{where}: {quoted(name)} state {quoted(key)} of parameter {i} is {value.dtype} "
                                         f"{tuple(value.shape)}, the parameter's {param.dtype} {want}")
            out[key] = value
        state[int(i)] = out
    groups = [{k: tuple(v) if isinstance(f[k], tuple) else v for k, v in g.items()} for g, f in zip(groups, fresh)]
    return {"state": state, "param_groups": groups}


def _restore_optimizer(name: str, opt: Any, flat: dict[str, Any], tensors: dict[str, Any], where: Any = "checkpoint") -> None:
    opt.load_state_dict(_optimizer_state(name, opt, flat, tensors, where))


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
        raise ModelFileError(f"{where}: does not fit the run ({excerpt(str(err), 200)})") from None
    version, internal, gauss = rng["python"]
    random.setstate((version, tuple(internal), gauss))
    np.random.set_state(rng["numpy"])
    torch.set_rng_state(ckpt.tensors["rng/torch"])
    return state


def is_complete(path: Path) -> bool:
    """Whether a checkpoint folder was written to the end: its state.json (written last) is there. Anything
    there counts (a FIFO, a link): :func:`read` refuses what is not a regular file, it is not skipped."""
    return (path / STATE_FILE).exists() or (path / STATE_FILE).is_symlink()


def replay_bytes(model: ModelFolder) -> dict[str, int]:
    """The bytes of each replay-buffer array a checkpoint of ``model``'s run holds (none without a replay
    buffer): SB3's ``ReplayBuffer`` of ``buffer_size`` transitions of the model's spaces, float32, split
    over ``num_envs``. They bound those members of ``arrays.npz`` (:data:`agents.limits.MAX_CHECKPOINT_ARRAY_BYTES`
    bounds the rest)."""
    size = getattr(model.args, "buffer_size", None)
    if size is None:
        return {}
    n_envs = model.args.num_envs
    rows = max(size // n_envs, 1) * n_envs
    obs, act = math.prod(model.observation_shape), math.prod(model.action_shape)
    header = limits.MAX_NPY_HEADER_BYTES
    per = {"observations": obs, "next_observations": obs, "actions": act, "rewards": 1, "dones": 1, "timeouts": 1}
    return {f"model.replay_buffer.{k}": rows * n * 4 + header for k, n in per.items()}


_OBSERVATION_ARRAYS = {"model._last_obs": 1, "model._last_original_obs": 1, "model.replay_buffer.observations": 2,
                       "model.replay_buffer.next_observations": 2}
"""Arrays of observations (after this many leading axes: envs, or rows and envs) in an SB3 checkpoint."""


def _check_arrays(arrays: dict[str, np.ndarray], model: ModelFolder, where: Path) -> None:
    """No NaN in any array; infinities only in the envs' state (the physics marks times not yet reached so);
    observations and actions of the model's shapes (the rest is compared with the run's objects on restore)."""
    shapes = {**{k: (n, model.observation_shape) for k, n in _OBSERVATION_ARRAYS.items()},
              "model.replay_buffer.actions": (2, model.action_shape)}
    for name, (lead, shape) in shapes.items():
        if name in arrays and arrays[name].shape[lead:] != tuple(shape):
            raise ModelFileError(f"{where}: member {quoted(name)}: shape {arrays[name].shape}, but model.json's "
                                 f"spaces are {tuple(shape)}")
    for name, value in arrays.items():
        if value.dtype.kind != "f":
            continue
        bad = np.isnan(value).any() if name.startswith("env") else not np.isfinite(value).all()
        if bad:
            raise ModelFileError(f"{where}: member {quoted(name)}: holds {'NaN' if name.startswith('env') else 'NaN or infinite'} "
                                 "values")


def _check_generators(trees: dict[str, Any], arrays: dict[str, np.ndarray], tensors: dict[str, Any], where: Path,
                      tensor_file: Path) -> None:
    """The saved generators (Python's, numpy's, an action space's, torch's) are valid states: each is set on
    a fresh generator of its kind here, so that a resume cannot fail on one after work has started."""
    import torch

    try:
        rng = from_tree(trees["rng"], arrays, None, "rng")
        if not isinstance(rng, dict) or not {"python", "numpy"} <= set(rng):
            raise ValueError("rng: needs the python and numpy generators")
        version, internal, gauss = rng["python"]
        random.Random().setstate((version, tuple(internal), gauss))
        np.random.RandomState().set_state(rng["numpy"])
    except (ValueError, KeyError, TypeError, OverflowError, IndexError) as err:
        raise ModelFileError(f"{where}: a saved generator is not valid ({excerpt(str(err), 120)})") from None
    state = tensors["rng/torch"]
    try:
        if state.dtype != torch.uint8 or state.dim() != 1:
            raise RuntimeError("not a 1-D uint8 tensor")
        torch.Generator().set_state(state)
    except RuntimeError as err:
        raise ModelFileError(f"{tensor_file}: tensor 'rng/torch' is not a torch generator state "
                             f"({excerpt(str(err), 80)})") from None


def _network_optimizers(network: Any, desc: dict[str, Any], tensors: dict[str, Any], where: Path) -> None:
    """Check the saved optimizers that belong to the policy network (``policy.optimizer``, SAC's
    ``actor.optimizer`` ...) against the rebuilt network's own: settings and every state tensor's shape."""
    for name, flat in desc["optimizers"].items():
        owner: Any = network
        try:
            for part in name.removeprefix("policy.").split("."):
                owner = getattr(owner, part)
        except AttributeError:
            continue  # the algorithm's own (SAC's ent_coef_optimizer): checked when it is restored
        _optimizer_state(name, owner, flat, tensors, where)


def read(path: str | Path, args: Any = None) -> Checkpoint:
    """Check a checkpoint folder whole and read it (ModelFileError naming the file for anything it should not hold).

    ``args``: the config of the run it is read for; the checkpoint's model must have been
    written with it (all but ``total_timesteps``), and it bounds the replay buffer. Checked
    here, before a resume starts any work: every file (regular, inside the folder, within
    :mod:`agents.limits`), the model folder (:func:`agents.modelfile.read_model`, its tensors
    and statistics), the arrays (no NaN; infinities only in the envs' state), the tensors
    (finite), the optimizers' settings (a learning rate in (0, 1], ...) and, for the
    network's optimizers, every state tensor's shape, and every saved generator. What can
    only be compared with the run's live objects (the envs' state, SAC's entropy optimizer)
    is checked by :func:`restore`, before anything is printed or trained.
    """
    path = Path(path)
    names = entries(path)
    if "model.zip" in names:
        raise ModelFileError(f"{path}: a checkpoint of apc-bench 0.1 (an SB3 model.zip, which can carry pickled code) "
                             f"cannot be resumed; convert its model once if you trust it (apc-bench convert-model "
                             f"{path / 'model.zip'} --out DIR) or start a new run")
    check_entries(path, names, FILES, "file")
    where = path / STATE_FILE
    state = read_json(member(path, STATE_FILE), STATE_KEYS, limits.MAX_STATE_JSON_BYTES)
    fmt, version = state["format"], state["format_version"]
    if fmt != FORMAT or type(version) is not int or version != FORMAT_VERSION:
        raise ModelFileError(f"{where}: format {quoted(fmt)} version {excerpt(version, 20)}; "
                             f"this apc-bench reads {FORMAT!r} version {FORMAT_VERSION}")
    step = state["step"]
    if type(step) is not int or not 0 <= step <= limits.MAX_TIMESTEPS:
        raise ModelFileError(f"{where}: step must be an integer in 0..{limits.MAX_TIMESTEPS:.0e}, got {excerpt(step, 30)}")
    wall, seed, resumed = state["wall_s"], state["seed"], state["resumed_from"]
    if type(wall) not in (int, float) or wall < 0 or type(seed) is not int or not (resumed is None or isinstance(resumed, str)):
        raise ModelFileError(f"{where}: wall_s, seed or resumed_from is not what a checkpoint records")
    trees = state["trees"]
    if not isinstance(trees, dict):
        raise ModelFileError(f"{where}: trees must be an object")
    check_entries(where, trees, TREES, "tree")
    try:
        keys = set().union(*(array_keys(trees[t], t) for t in TREES))
    except ValueError as err:
        raise ModelFileError(f"{where}: {excerpt(str(err), 160)}") from None
    tensor_keys = check_torch_entry(state["torch"], where)
    model = read_model(path / MODEL_DIR)
    if model.algo != state["algo"] or model.num_timesteps != step:
        raise ModelFileError(f"{where}: algo {quoted(state['algo'])} at step {step}, but its model is "
                             f"{model.algo!r} at step {model.num_timesteps}")
    if args is not None:
        mine, theirs = to_dict(args), to_dict(model.args)
        for key, value in theirs.items():
            if key != "total_timesteps" and mine.get(key) != value:
                raise ModelFileError(f"{path / MODEL_DIR / 'config.yaml'}: {key} is {excerpt(value, 40)}, the run's "
                                     f"{excerpt(mine.get(key), 40)}: the checkpoint was written by another config")
    arrays = read_arrays(member(path, ARRAY_FILE), keys, limits.MAX_CHECKPOINT_ARRAY_BYTES,
                         budget=replay_bytes(model), finite=False)
    _check_arrays(arrays, model, path / ARRAY_FILE)
    tensors = read_tensors(member(path, TENSOR_FILE), tensor_keys, limits.MAX_OPTIMIZER_BYTES)
    _check_generators(trees, arrays, tensors, where, path / TENSOR_FILE)
    network = build_network(model)
    policy = read_policy_tensors(model, network)
    load_tensors_into(network, policy, model.policy_file)  # the tensors fit the config's network
    _network_optimizers(network, state["torch"], tensors, where)
    if model.norm_file is not None:
        read_stats(member(model.path, NORM_FILE), model.args, model.observation_shape)
    return Checkpoint(path, state, arrays, tensors, model, policy)


def restore(ckpt: Checkpoint, model: Any) -> None:
    """Put a checkpoint's state into ``model``, an SB3 algorithm built afresh from the run's config.

    Order: the network, optimizers and variables; the algorithm's counters and buffers; the
    VecEnv chain (its base env is reset once first, so that every piece of state exists to
    be replaced); the generators last. Every piece must fit the run's own (shapes, dtypes,
    ranges: ModelFileError otherwise). Then the resumed run's first step is taken once and
    undone (the checkpoint applied again): a state that cannot be stepped, or steps to
    non-finite observations or rewards (an absurd but finite pitch, say), is refused here,
    before anything is printed or trained, instead of failing in the middle of training.
    """
    _apply(ckpt, model)
    where = ckpt.path / STATE_FILE
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):  # an overflow here is refused in one line
            warnings.simplefilter("ignore")
            actions, _ = model.predict(model._last_obs, deterministic=True)
            obs, rewards, _, _ = model.get_env().step(actions)
            finite = np.isfinite(actions).all() and np.isfinite(rewards).all() and np.isfinite(obs).all()
    except (ValueError, ArithmeticError, IndexError) as err:
        raise ModelFileError(f"{where}: the run it holds cannot be stepped ({excerpt(str(err), 120)})") from None
    if not finite:
        raise ModelFileError(f"{where}: the run it holds steps to non-finite actions, observations or rewards")
    _apply(ckpt, model)


def _apply(ckpt: Checkpoint, model: Any) -> None:
    load_tensors_into(model.policy, ckpt.policy, ckpt.model.policy_file)
    trees, where = ckpt.state["trees"], ckpt.path / STATE_FILE
    try:
        set_torch_state(model, ckpt.state["torch"], ckpt.tensors, where)
    except (KeyError, AttributeError, RuntimeError, ValueError, TypeError) as err:
        if isinstance(err, ModelFileError):
            raise
        raise ModelFileError(f"{where}: its optimizers do not fit the run ({excerpt(str(err), 200)})") from None
    try:
        set_model_state(model, from_tree(trees["model"], ckpt.arrays, model_state(model), "model"))
        chain = env_chain(model.get_env())
        layers = [entry["~dict"] for entry in trees["env"]["~list"]]
        names = [entry["layer"] for entry in layers]
        if names != [type(layer).__name__ for layer in chain]:
            raise ModelFileError(f"{where}: saved env layers {excerpt(names, 100)} do not fit the run's "
                                 f"{[type(layer).__name__ for layer in chain]}")
        chain[-1].reset()
        classes = core_dataclasses()  # for state the core builds on demand (None in a fresh env)
        for i, (layer, entry) in enumerate(zip(chain, layers)):
            template = layer_state(layer)
            if isinstance(layer, VecNormalize):  # a fresh wrapper's placeholders: set_layer_state checks these
                template.update(old_obs=None, old_reward=None)
            set_layer_state(layer, from_tree(entry["state"], ckpt.arrays, template, f"env[{i}]", classes))
        set_rng_state(model, from_tree(trees["rng"], ckpt.arrays, rng_state(model), "rng"))
    except (ValueError, KeyError, TypeError, IndexError, OverflowError) as err:
        if isinstance(err, ModelFileError):
            raise
        raise ModelFileError(f"{where}: does not fit the run ({excerpt(str(err), 200)})") from None
