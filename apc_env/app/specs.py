"""Policy specs: the one place where a name or a path becomes a policy factory.

A *spec* is what a user types: a baseline's name (``ccl_tcl``), the path of a saved agent
(a run folder ``runs/ppo``, or its model folder ``runs/ppo/model``), or ``NAME=PATH`` to
give an agent a name of its own. The library's :func:`apc_env.evaluation.evaluate` takes
only policies and factories; the application (CLI, leaderboard, reproduce) resolves specs
here, so that the library never imports ``baselines`` or ``agents``.

A policy's name becomes a file name (the leaderboard's ``runs/{scenario}/{policy}_seed{seed}.json``),
so it must be a plain name (:func:`check_name`). An agent given by path is named after its
run folder: ``runs/ppo`` and ``runs/ppo/model`` are both ``ppo``.

:func:`evaluate` is the name-resolving convenience of the README's quick start:
``from apc_env.app import evaluate; evaluate("ccl_tcl", "paper_12.25", seeds=[0, 1])``.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path
from typing import Any

from ..evaluation import RunResult, evaluate as _evaluate_policy
from ..safeio import UnsafeFileError, check_path_text, excerpt, sha256_regular
from ..scenario import Scenario, load_scenario
from ..scoring import REFERENCE_POLICY

__all__ = ["SpecError", "PolicySpec", "cannot_act", "check_name", "check_spec", "evaluate", "identity", "model_digest",
           "parse_spec"]

PLAIN_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")
"""A name that is safe as a file name: letters, digits, ``_``, ``-`` and ``.``, not starting with ``.`` or ``-``."""


class SpecError(ValueError):
    """A policy spec that names nothing the application can load (a user error)."""


class PolicySpec:
    """A resolved spec: a display name and a factory ``layout -> policy``.

    A module-level class with plain attributes, so that it pickles into spawned workers
    (the leaderboard's process pool) and loads the agent there, not in the parent.
    """

    def __init__(self, name: str, baseline: str | None = None, path: str | None = None) -> None:
        self.__name__ = name
        self.name = name
        self.baseline = baseline
        self.path = path

    @property
    def privileged(self) -> bool:
        """Whether the policy reads the simulator's internal state (ranked apart, never a competitor)."""
        if self.baseline is None:
            return False
        from baselines import BASELINES

        return bool(getattr(BASELINES[self.baseline], "privileged", False))

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """Keywords the evaluation env needs for this policy: an agent's env version and action mode."""
        if self.path is None:
            return {"privileged": True} if self.privileged else {}
        return dict(_policy_info(self.path)["env_kwargs"])  # the model's files read once per version of them

    def __call__(self, layout: Any) -> Any:
        if self.baseline is not None:
            from baselines import make_baseline

            return make_baseline(self.baseline, layout)
        from agents.loading import load_policy

        return load_policy(Path(self.path), layout)

    def __repr__(self) -> str:
        return f"PolicySpec({self.name!r}, baseline={self.baseline!r}, path={self.path!r})"


def check_name(name: str, what: str = "policy") -> str:
    """``name`` if it is a plain name (:data:`PLAIN_NAME`); SpecError otherwise."""
    if not PLAIN_NAME.fullmatch(name):
        raise SpecError(
            f"{what} name {excerpt(repr(name), 80)} is not a plain name: use letters, digits, _, - and . (not first), "
            "at most 64 characters (it names files of the results)"
        )
    return name


def _exists(path: str) -> bool:
    """Whether anything is at ``path``, never raising (a path too long or unreadable is not there)."""
    try:
        os.stat(path)
    except (OSError, ValueError):
        return False
    return True


def _default_name(path: str) -> str:
    """An agent's name from its path: the run folder's (``runs/ppo/model`` -> ``ppo``), or a file's stem."""
    p = Path(path).resolve()
    name = p.name if os.path.isdir(p) else p.stem
    return p.parent.name if name == "model" else name


def _split_label(spec: str) -> tuple[str | None, str]:
    """``NAME=PATH`` -> (NAME, PATH) when PATH exists and ``spec`` itself is not a file; else (None, spec)."""
    if "=" in spec and not _exists(spec):
        name, path = spec.split("=", 1)
        if name and _exists(path):
            return name, path
    return None, spec


def parse_spec(spec: str | PolicySpec) -> PolicySpec:
    """The :class:`PolicySpec` of a baseline name, an agent's path or ``NAME=PATH`` (SpecError if none)."""
    if isinstance(spec, PolicySpec):
        return spec
    from baselines import BASELINES

    spec = str(spec)
    if spec in BASELINES:
        return PolicySpec(spec, baseline=spec)
    try:
        check_path_text(spec)
    except UnsafeFileError as err:
        raise SpecError(str(err)) from None
    label, path = _split_label(spec)
    if _exists(path) and not (os.path.isdir(path) or os.path.isfile(path)):
        raise SpecError(f"{excerpt(path, 200)}: not a saved agent (a FIFO, a device or a socket, not a folder)")
    if _exists(path):
        name = check_name(label) if label is not None else _default_name(path)
        if label is None and not PLAIN_NAME.fullmatch(name):
            raise SpecError(f"the agent {path!r} would be named {name!r}, which is not a plain name: "
                            f"label it NAME=PATH, e.g. agent={path}")
        return PolicySpec(name, path=path)
    raise SpecError(
        f"unknown policy {excerpt(repr(spec), 80)}: give a baseline ({', '.join(BASELINES)}), the path of a saved "
        "agent, or NAME=PATH"
    )


def check_spec(spec: str) -> None:
    """Raise :class:`SpecError` if ``spec`` cannot be resolved or, for an agent, if its files are refused.

    An agent's files are all checked here (``agents.loading.policy_info``: its config, its
    tensors against the network the config describes), so that a bad one is found before
    any work starts.
    """
    ps = parse_spec(spec)
    if ps.path is None:
        return
    from agents.loading import policy_info

    try:
        policy_info(ps.path)
    except ValueError as err:
        raise SpecError(str(err)) from err


def model_digest(spec: str | PolicySpec) -> str | None:
    """SHA-256 (hex) of a saved agent's model folder: every regular file in it, by name and content (the files
    its loader reads); None for a baseline. Two agents with equal digests act the same."""
    ps = parse_spec(spec)
    if ps.path is None:
        return None
    from agents.modelfile import model_dir

    folder = model_dir(ps.path)
    digest = hashlib.sha256()
    for entry in sorted(folder.iterdir()):
        if entry.is_file():
            digest.update(entry.name.encode() + b"\0" + bytes.fromhex(sha256_regular(entry, "model file")))
    return digest.hexdigest()


def identity(spec: str | PolicySpec) -> dict[str, Any]:
    """What a policy spec stands for, to tell whether two runs used the same policy: a baseline's name, or an
    agent's model folder (resolved: a run folder and its ``model/`` are one) and :func:`model_digest`
    (``{"baseline": ...}`` or ``{"path": ..., "model_sha256": ...}``)."""
    ps = parse_spec(spec)
    if ps.path is None:
        return {"baseline": ps.baseline}
    from agents.modelfile import model_dir

    return {"path": str(model_dir(ps.path).resolve()), "model_sha256": model_digest(ps)}


_INFO_CACHE: dict[tuple, dict[str, Any]] = {}


def _policy_info(path: str) -> dict[str, Any]:
    """``agents.loading.policy_info`` (which loads and checks the whole model), once per model folder
    and version of its files in this process: a leaderboard asks it for every scenario."""
    from agents.loading import policy_info

    folder = Path(path)
    stamp = tuple((p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in sorted(folder.rglob("*")) if p.is_file())
    key = (str(folder.resolve()), stamp)
    if key not in _INFO_CACHE:
        _INFO_CACHE[key] = policy_info(path)
    return _INFO_CACHE[key]


def cannot_act(spec: str | PolicySpec, scenario: str | Scenario) -> str | None:
    """Why a policy cannot act on a scenario (a single-agent or per-turbine agent's turbine count), or None."""
    ps = parse_spec(spec)
    if ps.path is None:
        return None
    info = _policy_info(ps.path)
    trained = info["n_turbines"]
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if trained is not None and trained != sc.n_turbines:
        from agents.algos import algorithm

        kind = "per-turbine" if algorithm(info["algo"]).shared else "single-agent"
        return f"a {kind} policy for {trained} turbines cannot act on {sc.name} ({sc.n_turbines} turbines)"
    return None


def reference_spec() -> PolicySpec:
    """The score's reference policy (``ccl_tcl``) as a factory."""
    return parse_spec(REFERENCE_POLICY)


def evaluate(policy: Any, scenario: str | Scenario, seeds=(0,), *, score: bool = True, **kwargs: Any) -> list[RunResult]:
    """:func:`apc_env.evaluation.evaluate` that also takes a spec (a baseline name or an agent's path).

    ``score=True`` (the default) also runs the reference (``ccl_tcl``) on the same seeds and
    adds each run's primary ``score``.
    """
    if isinstance(policy, (str, PolicySpec)):
        policy = parse_spec(policy)
    if score:
        kwargs.setdefault("reference", reference_spec())
    return _evaluate_policy(policy, scenario, seeds, **kwargs)
