"""The one table of RL algorithms: ``apc-bench train --algo``, the configs, loading and resuming read it.

Adding an algorithm is its training script and its shipped config, plus one row here. The
table itself imports nothing heavy (the CLI builds ``--algo`` from it without torch); the
script is imported when it is needed (:func:`script`).

A script module provides:

- ``Args``: its hyperparameters, a dataclass extending :class:`agents.common.BaseArgs`
  (every field required in a config file); its ``validate()`` reads no file (it also checks
  a saved model's config), its ``check_scenarios()`` the checks that need the scenario files
  (run before training only);
- ``main(args, out_dir, resume=False, progress=True, callbacks=None) -> Path``: train into a
  run folder (:mod:`agents.runner`) and return the saved model folder;
- ``build_network(args, observation_space, action_space, acting=False)``: the policy network, built from
  the config alone (``acting``: to act only, without an optimizer) (an object with SB3's ``predict(obs, deterministic=...)``, an
  ``observation_space`` and torch's ``state_dict``/``load_state_dict``), into which a saved
  model's tensors are loaded (:mod:`agents.loading`): no SB3 ``load``, nothing unpickled;
- ``parameter_count(args, observation_shape, action_shape)``: the number of parameters
  ``build_network`` will allocate, computed from the config alone, so that a saved model's
  declared sizes are checked before anything is built (:data:`agents.limits.MAX_PARAMETERS`;
  ``tests/test_model_files.py`` holds each script's count to its built network);
- ``make_policy(args, network, layout, normalizer, positions=None, name="agent")``: the
  benchmark policy around a network (features, normalisation, residual composition).

and optionally:

- ``check_train(args, resume)``: what ``apc-bench train`` refuses before any work (ValueError,
  one line), beyond the config and the run folder: e.g. a missing extra;
- ``trained_turbines(folder)``: the number of turbines a saved model acts on (None: any),
  when the row's ``shared`` does not decide it alone.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType


@dataclass(frozen=True)
class Algorithm:
    """One row of the table."""

    name: str
    """as ``--algo`` and a config's ``algo:`` spell it"""
    script: str
    """the training script's module"""
    config: str
    """the shipped config in ``configs/agents/``"""
    shared: bool
    """one network acts for each turbine (any layout); False: one network dispatches all N"""
    summary: str
    """one line for ``--help``"""
    extra: str = "train"
    """the install extra its training needs (``train``; ``ray`` for RLlib); loading a saved model needs only ``train``"""


ALGORITHMS: dict[str, Algorithm] = {
    a.name: a
    for a in (
        Algorithm("ppo", "agents.ppo", "ppo.yaml", False, "PPO, one agent dispatching every turbine"),
        Algorithm("sac", "agents.sac", "sac.yaml", False, "SAC, one agent dispatching every turbine"),
        Algorithm("ppo-ma", "agents.ppo_ma", "ppo_ma.yaml", True, "parameter-shared PPO, one network per turbine"),
        Algorithm("rppo", "agents.rppo", "rppo.yaml", False, "recurrent PPO (LSTM, sb3-contrib), one agent dispatching every turbine"),
        Algorithm("ars", "agents.ars", "ars.yaml", True,
                  "augmented random search (Mania et al. 2018) of one network per turbine, on whole-episode returns"),
        Algorithm("rllib-ppo-ma", "agents.rllib_ppo_ma", "rllib_ppo_ma.yaml", True,
                  "RLlib multi-agent PPO over the PettingZoo env, a shared or a per-turbine policy ([ray] extra)",
                  extra="ray"),
    )
}
"""Algorithm name -> its row."""


def algorithm(name: str) -> Algorithm:
    """The row of ``name``; ValueError naming the choices for an unknown one."""
    if name not in ALGORITHMS:
        raise ValueError(f"algo: expected one of {', '.join(ALGORITHMS)}, got {name!r}")
    return ALGORITHMS[name]


def script(name: str) -> ModuleType:
    """The training script of ``name`` (imported on first use)."""
    return importlib.import_module(algorithm(name).script)


def args_class(name: str) -> type:
    """The ``Args`` dataclass of ``name``'s script."""
    return script(name).Args
