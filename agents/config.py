"""Strict hyperparameter files: YAML keyed by env id, loaded into an ``Args`` dataclass.

A file (``configs/agents/{ppo,sac,ppo_ma,rppo,rllib_ppo_ma}.yaml``) reads::

    version: 1
    algo: ppo                      # a name of agents.algos (ppo | sac | ppo-ma | ...): the script the file is for
    apc_env/WakedFarm-v1:          # hyperparameters per env id (rl-zoo3 style)
      seed: 1
      ...                          # every field of the script's Args dataclass

Loading is strict (FLORIS ``FromDictMixin.from_dict``), by the package's one loader
(:mod:`apc_env.loader`, driven by the ``Args`` dataclass's type hints): an unknown or a missing
key, a duplicate key or a value of the wrong type raises ``ValueError`` naming the file and the
key. Values are plain YAML (``yaml.SafeLoader``): nothing is evaluated. The resolved arguments (after
command-line overrides) are written back in the same format as ``config.yaml`` in the run
directory, so a run can be re-made from its own config and a trained model carries the
settings (action mode, normalisation) that :mod:`agents.loading` needs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, TypeVar

import yaml

from apc_env.loader import FieldError, Rule, check_keys, convert, load
from apc_env.registration import ENV_ID, ENV_ID_V0
from apc_env.safeio import excerpt
from apc_env.strict import read_yaml as _read_yaml

from .algos import ALGORITHMS

# ENV_ID (:mod:`apc_env.registration`, its one owner): the env id whose block a config file must hold; agents
# train on the scored task. (Agents of ``apc_env/WakedFarm-v0``, the first version, are not loaded any more:
# their observation and reward differ; retrain them on v1.)
OLD_ENV_IDS = (ENV_ID_V0,)
CONFIG_VERSION = 1
"""Format version of the agent config files."""

T = TypeVar("T")


def agents_config_dir() -> Path:
    """The folder of the shipped agent configs (``configs/agents``, packaged with the scenarios)."""
    from apc_env.scenario import scenarios_dir

    return scenarios_dir().parent / "agents"


def resolve_config_path(config: str | Path) -> Path:
    """A config path; a bare name such as ``ppo`` means the shipped ``configs/agents/ppo.yaml``."""
    path = Path(config).expanduser()
    if path.is_file():
        return path
    name = str(config)
    shipped = agents_config_dir() / (ALGORITHMS[name].config if name in ALGORITHMS else f"{name}.yaml")
    if path.suffix == "" and shipped.is_file():
        return shipped
    raise ValueError(f"config: no such file {str(config)!r} (nor a shipped config of that name)")


def read_yaml(path: str | Path) -> Any:
    """Parse a config file with the package's strict loader (:mod:`apc_env.strict`)."""
    return _read_yaml(path, "config")


def load_config(path: str | Path, args_cls: type[T], algo: str | None = None, data: Any = None) -> tuple[str, T]:
    """``(algo, args)`` from a config file; ``algo`` (if given) must match the file's. ``data``: the file's
    parsed content, when the caller has read it already (the file is then not read again)."""
    data = read_yaml(path) if data is None else data
    where = f"config '{path}'"
    old = sorted(set(data) & set(OLD_ENV_IDS), key=str) if isinstance(data, dict) else []
    if old and ENV_ID not in data:
        raise ValueError(f"{where}: an agent config for {old[0]!r}, which this apc-bench's agents no longer train or "
                         f"load (its observation and reward differ): retrain on {ENV_ID!r}")
    try:
        check_keys(data, ("version", "algo", ENV_ID))
        convert(data["version"], int, Rule(choices=(CONFIG_VERSION,)), "version")
        convert(data["algo"], str, Rule(choices=tuple(ALGORITHMS)), "algo")
    except FieldError as err:
        raise ValueError(f"{where}: {err}") from None
    if algo is not None and data["algo"] != algo:
        raise ValueError(f"{where}: algo: the file is for {data['algo']!r}, not {algo!r}")
    return data["algo"], from_dict(args_cls, data[ENV_ID], where=f"{where}: {ENV_ID}")


def from_dict(args_cls: type[T], data: Any, where: str = "config") -> T:
    """Build ``args_cls`` from a dict with the package's strict loader (:func:`apc_env.loader.load`: every field
    required, no unknown key, each value of its field's type), then run its ``validate()`` (ranges)."""
    try:
        args = load(args_cls, data)
        check = getattr(args, "validate", None)
        if check is not None:
            check()
    except ValueError as err:
        raise ValueError(f"{where}: {excerpt(str(err), 300)}") from None
    return args


def _is_algo(value: Any) -> bool:
    return isinstance(value, str) and value in ALGORITHMS


def to_dict(args: Any) -> dict[str, Any]:
    """The fields of an ``Args`` dataclass as plain YAML-safe values."""
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(args)}


def save_config(path: str | Path, algo: str, args: Any) -> None:
    """Write the resolved config in the input format (``load_config`` reads it back)."""
    data = {"version": CONFIG_VERSION, "algo": algo, ENV_ID: to_dict(args)}
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None))


def read_saved_config(run_dir: str | Path) -> dict[str, Any]:
    """The raw ``config.yaml`` of a run or model folder (``algo`` and the env-id block)."""
    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        raise ValueError(f"{run_dir}: no config.yaml (a run and a saved model keep their config there)")
    data = read_yaml(path)
    if not isinstance(data, dict) or not _is_algo(data.get("algo")) or not isinstance(data.get(ENV_ID), dict):
        raise ValueError(f"{path}: not an agent config (needs 'algo' and an {ENV_ID!r} block)")
    return data


def read_run_config(run_dir: str | Path) -> tuple[str, Any]:
    """``(algo, args)`` of the ``config.yaml`` in a run or model folder, loaded strictly."""
    path = Path(run_dir) / "config.yaml"
    if not (path.exists() or path.is_symlink()):  # anything else there (a FIFO, a folder) is refused by the reader
        raise ValueError(f"{run_dir}: no config.yaml (a run and a saved model keep their config there)")
    return load_agent_config(path)


def load_agent_config(path: str | Path) -> tuple[str, Any]:
    """``(algo, args)`` of a config file of any algorithm (its ``algo:`` picks the ``Args`` class)."""
    from .algos import args_class

    data = read_yaml(path)
    if not isinstance(data, dict) or not _is_algo(data.get("algo")):
        raise ValueError(f"config '{path}': not an agent config (needs 'algo: {' | '.join(ALGORITHMS)}')")
    return load_config(path, args_class(data["algo"]), data=data)
