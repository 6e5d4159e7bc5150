"""Load a trained agent as a policy: rebuild its network from the config, load only tensors into it.

``load_policy(path, layout)`` turns a saved model (a model folder, or a run folder holding
``model/``, :mod:`agents.modelfile`) into an object with SB3's ``predict``
(:mod:`agents.policies`). The algorithm's script (:mod:`agents.algos`) builds the network
from the model's strict ``config.yaml``; the weights come from ``policy.safetensors`` and
the observation statistics from ``vecnormalize.npz`` (``allow_pickle=False``). Neither SB3's
``load`` nor ``pickle`` nor ``torch.load`` is on this path, so a model file cannot run code.

Everything a file can get wrong is a one-line :class:`~agents.safefiles.ModelFileError`: a
legacy SB3 zip (with the command that converts it), a missing config, an extra file, a
file that is not a regular file inside the folder, a declared size beyond
:mod:`agents.limits`, a tensor that does not fit the network the config describes, a NaN
weight, statistics of the wrong shape or a negative variance. Every size is checked before
it is allocated: the network's parameter count before it is built, the safetensors header
before the tensors are read (:func:`agents.modelfile.read_model`, :mod:`agents.safefiles`).
Nothing outside the folder is read (the config's training scenarios are not opened).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from apc_env.envs.observation import ObservationLayout

from .algos import algorithm, script
from .config import ENV_ID
from .modelfile import NORM_FILE, ModelFolder, load_tensors_into, read_model, read_policy_tensors
from .normalization import ObsNormalizer
from .safefiles import ModelFileError, member

__all__ = ["build_network", "load_network", "load_policy", "policy_info"]


def build_network(folder: ModelFolder, acting: bool = False) -> Any:
    """The untrained network of a model folder, as its config describes it (torch's RNG left untouched);
    ``acting``: built to act only, without an optimizer (a checkpoint's resume needs one)."""
    import torch

    obs_space = spaces.Box(-np.inf, np.inf, folder.observation_shape, dtype=np.float32)
    act_space = spaces.Box(-1.0, 1.0, folder.action_shape, dtype=np.float32)
    with torch.random.fork_rng(devices=[]):
        return script(folder.algo).build_network(folder.args, obs_space, act_space, acting)


def load_network(path: str | Path) -> tuple[ModelFolder, Any]:
    """``(folder, network)`` of a saved model: checked, rebuilt from its config, its tensors loaded."""
    folder = read_model(path)
    network = build_network(folder, acting=True)
    load_tensors_into(network, read_policy_tensors(folder, network), folder.policy_file)
    network.set_training_mode(False)
    return folder, network


def _normalizer(folder: ModelFolder) -> ObsNormalizer | None:
    if folder.norm_file is None:
        return None
    return ObsNormalizer.from_file(member(folder.path, NORM_FILE), folder.args, folder.observation_shape)


def policy_info(path: str | Path) -> dict[str, Any]:
    """What a saved agent is and where it can act; checks every file of it (ModelFileError).

    ``{"algo", "action_mode", "env_action_mode", "env_kwargs", "n_turbines", "env_id"}``; ``env_kwargs`` are
    the env keywords the agent must act in (its env version and, for an agent of the allocation modes, the
    env's ``action_mode``: :meth:`agents.common.BaseArgs.interface_kwargs`); ``n_turbines`` is None for a
    parameter-shared agent (one network per turbine), which acts on any number of turbines
    (a script's ``trained_turbines`` decides, when it has one: per-turbine policies);
    ``env_id`` is the env the agent was trained on (its observation layout).
    """
    folder, _ = load_network(path)
    _normalizer(folder)
    module = script(folder.algo)
    if hasattr(module, "trained_turbines"):
        n_turbines = module.trained_turbines(folder)
    else:
        n_turbines = None if algorithm(folder.algo).shared else folder.action_shape[0]
    return {"algo": folder.algo, "action_mode": folder.args.action_mode, "env_action_mode": folder.args.env_action_mode,
            "env_kwargs": folder.args.interface_kwargs(), "n_turbines": n_turbines, "env_id": ENV_ID}


def load_policy(path: str | Path, layout: ObservationLayout, positions: np.ndarray | None = None,
                name: str | None = None) -> Any:
    """A saved agent as a policy with ``predict`` for an env's :class:`ObservationLayout`.

    A single-agent model acts only on the number of turbines it was trained on (ValueError
    otherwise); a parameter-shared one on any. ``positions`` ((N, 2),
    :func:`agents.multiagent.turbine_positions`) is needed only by a parameter-shared model
    trained with ``use_positions: true``. ``name`` defaults to the folder's name.

    The policy's ``env_kwargs`` are the env keywords it acts in (:func:`policy_info`), which
    :func:`apc_env.evaluation.evaluate` reads: an agent trained in the env's ``shares`` mode is
    evaluated in it.
    """
    folder, network = load_network(path)
    label = name or (folder.path.parent.name if folder.path.name == "model" else folder.path.name)
    env_kwargs = folder.args.interface_kwargs()
    try:
        policy = script(folder.algo).make_policy(folder.args, network, layout, _normalizer(folder),
                                                 positions=positions, name=label)
    except ModelFileError:
        raise
    except ValueError as err:
        raise ValueError(f"{folder.path}: {err}") from None
    policy.env_kwargs = env_kwargs
    return policy
