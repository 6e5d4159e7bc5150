"""The native batched Gymnasium ``VectorEnv``: ``num_envs`` farms on one batched core state.

Sub-env i behaves exactly (bitwise) like ``WakedFarmEnv`` reset with seed ``s + i`` when the
vector env is reset with seed ``s``: each sub-env has its own generator, and the core's
farms do not interact. A step is one call of the core for all farms; Python loops run only
over the sub-envs being reset (each draws its own scenario).

Autoreset (``metadata["autoreset_mode"]``): ``NEXT_STEP`` (default, as Gymnasium's own
vector envs) resets a finished sub-env on the following ``step``, ignoring its action and
returning its reset observation with reward 0; ``SAME_STEP`` resets it within the step that
ended it and returns the final observation in ``info["final_obs"]`` (object array, None
where not final) and the final info in ``info["final_info"]``; ``DISABLED`` never resets by
itself: the caller resets finished sub-envs with ``reset(options={"reset_mask": mask})``
(TorchRL's preferred mode), and stepping one that has ended is an error. Infos are dicts
of arrays with a leading ``num_envs`` axis and ``_key`` boolean masks; reset and step give
the same keys (the reward terms are 0 for a sub-env that was just reset).

Snapshot and restore (the single env's spec sheet, ``WakedFarmEnv``, says what a snapshot
holds): ``snap = venv.snapshot()`` copies every sub-env's episode, generator and pending
autoreset; ``venv.restore(snap)`` continues from it, bitwise, as often as wanted.
``venv.snapshot(farms)`` takes the sub-envs ``farms`` only, in that order and with
repeats, for a vector env of ``len(farms)`` sub-envs of the same scenario: a planner rolls K
candidates of each of B farms forward as one batch of B K sub-envs with
``big.load_state_dict(venv.snapshot(np.repeat(np.arange(B), K)))`` (``baselines.search``).
"""

from __future__ import annotations

import copy
import dataclasses
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from apc_env.core import SimParams, check_memory, layout_nbytes
from apc_env.scenario import Scenario

from .draws import resolve
from .episodes import INFO_KEYS, EpisodeBatch
from .scada import Scada
from .observation import ObservationLayout, check_action, check_action_form, non_finite_error
from .render import RENDER_MODES, FarmRenderer, check_render_mode
from .state import copy_generator

__all__ = ["WakedFarmVectorEnv", "parse_autoreset_mode"]


class WakedFarmVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`~apc_env.envs.gym_env.WakedFarmEnv` on one batched core.

    Same keywords as the single env (``scenario``, overrides, ``thrust_weight``,
    ``render_mode``, ``sim``, ``privileged``, ``action_mode``); ``scenario`` may also be a sequence of
    ``num_envs`` scenarios (names, paths or objects; the overrides apply to each), sub-env i playing
    the i-th: they must share the farm layout and control step, and may differ in anything else
    (episode length, set points, SCADA), each sub-env exactly as in a vector env of its scenario
    alone. Plus ``autoreset_mode`` (an ``AutoresetMode`` or its name as a
    string, ``"next_step"``, ``"same_step"``, ``"disabled"``). ``reset(seed=s)`` seeds sub-env i
    with ``s + i``; a list of seeds (None entries keep a sub-env's generator) is accepted;
    ``options={"reset_mask": mask}`` resets only the masked sub-envs. ``info_keys`` (default:
    all) keeps only those entries in ``info``: ``()`` skips building it, which training loops
    that read no info (the SB3 bridge) use. ``num_threads`` (default: ``sim``'s, ``"auto"``) splits
    the farms of each step over numba's threads (it replaces ``SimParams.num_threads`` of ``sim``):
    ``"auto"`` runs threads only while the machine's other processes leave the cores free and the
    timed calls show they pay (never under 128 farms; 1.2-1.5 x serial on idle cores, no threaded
    call beside busy ones), 1 runs serial, a larger number fixes the count (for a machine whose
    cores are idle), see ``docs/speed.md``.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | Scenario | Any = "paper_13",
        *,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        thrust_weight: float = 0.0,
        render_mode: str | None = None,
        sim: SimParams | None = None,
        version: int = 1,
        privileged: bool = False,
        action_mode: str = "demand",
        info_keys: Sequence[str] | None = None,
        num_threads: int | str | None = None,
        **overrides: Any,
    ) -> None:
        mode = parse_autoreset_mode(autoreset_mode)
        bases, sim = _resolve_all(scenario, sim, overrides, num_envs)
        if num_threads is not None:
            sim = dataclasses.replace(sim, num_threads=num_threads)
        _check_batch_memory(num_envs, bases, sim)
        self.render_mode = check_render_mode(render_mode)
        self._batch = EpisodeBatch(bases, sim, num_envs, thrust_weight, version=version, privileged=privileged,
                                   action_mode=action_mode)
        base = self._batch.base
        self.num_envs = self._batch.num
        self.info_keys = self._check_info_keys(info_keys)
        self._info_mask_keys = tuple("_" + key for key in self.info_keys)
        self.autoreset_mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        n = base.n_turbines
        self.base_scenario = base
        """The base scenario (of sub-env 0 when each sub-env has its own: ``base_scenarios``)."""
        self.base_scenarios: list[Scenario] = list(self._batch.bases)
        """Each sub-env's base scenario."""
        self.obs_layout: ObservationLayout = self._batch.layout
        self.single_observation_space = self.obs_layout.space()
        self.single_action_space = spaces.Box(-1.0, 1.0, (n,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.turbine_xy_m = self._batch.turbine_xy_m
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._renderer: FarmRenderer | None = None
        self._history: deque | None = deque(maxlen=FarmRenderer.history_steps) if render_mode else None

    # ------------------------------------------------------------------ properties
    @property
    def scenarios(self) -> list[Scenario]:
        """The concrete scenario of each sub-env's current episode."""
        return list(self._batch.scenarios)

    @property
    def model(self):
        return self._batch.model

    @property
    def version(self) -> int:
        """The env version: 1 (``WakedFarm-v1``) or 0 (``WakedFarm-v0``)."""
        return self._batch.version

    @property
    def action_mode(self) -> str:
        """What an action is: ``"demand"``, ``"shares"`` or ``"shares_ccl"`` (the single env's Action Space)."""
        return self._batch.action_mode

    @property
    def state(self):
        """The core's batched :class:`apc_env.core.FarmState`."""
        return self._batch.state

    @property
    def np_randoms(self) -> list[np.random.Generator | None]:
        """Each sub-env's generator (what ``env.np_random`` is for a single env)."""
        return list(self._rngs)

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        b = self._batch
        mask = None
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(f"options['reset_mask']: expected a bool array of shape ({self.num_envs},), got {mask.dtype} {mask.shape}")
            if not mask.any():
                raise ValueError("options['reset_mask']: must contain at least one True")
            if b.state is None and not mask.all():
                raise ValueError("options['reset_mask']: the first reset must reset every sub-env")
        seeds = self._seed_list(seed)
        chosen = range(self.num_envs) if mask is None else np.flatnonzero(mask)
        for i in chosen:
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
        b.reset(self._rngs, None if mask is None or mask.all() else mask)
        if mask is None:
            self._autoreset[:] = False
        else:
            self._autoreset[mask] = False
        if self._history is not None:
            self._history.clear()
            self._record()
        info = self._info(np.ones(self.num_envs, bool) if mask is None else mask)
        return b.observation(), info

    def step(self, actions: Any):
        b = self._batch
        if b.state is None:
            raise RuntimeError("step() before reset(): call reset() first")
        mode_next = self.autoreset_mode == AutoresetMode.NEXT_STEP
        resetting = self._autoreset if mode_next and self._autoreset.any() else None
        if self.autoreset_mode == AutoresetMode.DISABLED and b.truncated.any():
            self._refuse_ended(actions)
        # the farms resetting are stepped with actions 0 and replaced below (all resetting: nothing steps)
        if not b.step(check_action_form(actions, b.action_shape, "actions"), skip=resetting):
            raise non_finite_error("actions")
        if resetting is not None:
            b.reset(self._rngs, None if resetting.all() else resetting)
        truncated = b.truncated  # a new array
        if self._history is not None:
            self._record()
        obs = b.observation()
        info = self._info(None)
        # the batch never writes into its reward array (each step and reset makes a new one)
        reward = b.reward if resetting is None else np.where(resetting, 0.0, b.reward)
        terminated = np.zeros(self.num_envs, dtype=bool)
        if mode_next:
            self._autoreset = truncated.copy()  # reset() writes into it; the user holds truncated
        elif self.autoreset_mode == AutoresetMode.SAME_STEP and truncated.any():
            info = self._reset_same_step(obs, info, truncated)
        return obs, reward, terminated, truncated, info

    def _reset_same_step(self, obs: np.ndarray, info: dict[str, Any], truncated: np.ndarray) -> dict[str, Any]:
        """``SAME_STEP``: reset the sub-envs that have just ended, their reset observations written into ``obs``;
        the step's info with their reset rows, and their final observations and infos."""
        b = self._batch
        final_obs = np.full(self.num_envs, None, dtype=object)
        for i in np.flatnonzero(truncated):
            final_obs[i] = obs[i].copy()
        final_info = _masked(info, truncated)
        b.reset(self._rngs, None if truncated.all() else truncated)
        new_obs = b.observation()
        obs[truncated] = new_obs[truncated]
        fresh = self._info(truncated)
        info = _merge_rows(info, fresh, truncated)
        info["final_obs"], info["_final_obs"] = final_obs, truncated.copy()
        info["final_info"], info["_final_info"] = final_info, truncated.copy()
        return info

    def _refuse_ended(self, actions: Any) -> None:
        """The error of a step with ``autoreset_mode`` DISABLED while a sub-env has ended (a bad action is
        named first)."""
        b = self._batch
        check_action(actions, b.action_shape, "actions")
        ended = np.flatnonzero(b.truncated).tolist()
        raise RuntimeError(
            f"step(): sub-envs {ended} have ended and autoreset_mode is DISABLED; "
            "reset them first with reset(options={'reset_mask': mask})"
        )

    def render(self):
        """Frames of every sub-env (``rgb_array``), or None after showing sub-env 0 (``human``)."""
        if self.render_mode is None:
            return None
        if self._batch.state is None:
            raise RuntimeError("render() before reset(): call reset() first")
        if self._renderer is None:
            self._renderer = FarmRenderer(self.turbine_xy_m, self._batch.rated_power_w)
        if self.render_mode == "human":
            self._renderer.show(self._batch, 0, self._history_of(0))
            return None
        return tuple(self._renderer.frame(self._batch, i, self._history_of(i)) for i in range(self.num_envs))

    def render_env(self, index: int) -> np.ndarray:
        """The rgb frame of one sub-env."""
        if self._renderer is None:
            self._renderer = FarmRenderer(self.turbine_xy_m, self._batch.rated_power_w)
        return self._renderer.frame(self._batch, index, self._history_of(index))

    def close_extras(self, **kwargs: Any) -> None:
        # getattr: VectorEnv.__del__ closes an env whose __init__ raised before _renderer was set
        renderer = getattr(self, "_renderer", None)
        if renderer is not None:
            renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ saved state
    def state_dict(self) -> dict[str, Any]:
        """Everything that continues an episode exactly: the batch, each sub-env's generator, the
        pending autoresets. Live objects, which the env goes on stepping in place (as a torch module's
        ``state_dict`` holds its live tensors): save them (:mod:`apc_env.envs.state`, what a training
        checkpoint does) or take a :meth:`snapshot` to come back to. Not the render history."""
        return {"batch": self._batch.state_dict(), "rngs": list(self._rngs), "autoreset": self._autoreset.copy()}

    def snapshot(self, farms: Sequence[int] | np.ndarray | None = None) -> dict[str, Any]:
        """An independent copy of the episodes now, to :meth:`restore` any number of times.

        ``farms`` (default: every sub-env, in order) takes only those sub-envs, in the given order
        and repeats allowed: the snapshot of a vector env of ``len(farms)`` sub-envs whose sub-env
        j has the base scenario of sub-env ``farms[j]`` (``base_scenarios``) and continues exactly
        as that sub-env of this one. That is
        what a planner needs to roll K candidates of each farm forward in one batch
        (``farms = np.repeat(np.arange(num_envs), K)``). Everything random is in it (each
        sub-env's generator, the SCADA noise generators and their drawn blocks, the inflow
        series), so a restored env replays the same observations, rewards and infos, to the bit.
        """
        idx = np.arange(self.num_envs) if farms is None else np.asarray(farms, dtype=np.int64)
        batch = self._batch.take_state(idx)
        rngs = [copy_generator(self._rngs[i]) for i in idx]
        return {"batch": batch, "rngs": rngs, "autoreset": self._autoreset[idx]}

    def restore(self, snapshot: dict[str, Any]) -> None:
        """Continue from a :meth:`snapshot` (of this env, or of sub-envs of one of this scenario, as many
        as this env has); the snapshot stays as it was, to be restored again."""
        self.load_state_dict(copy.deepcopy(snapshot))

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        """Continue from a :meth:`state_dict` (or a :meth:`snapshot`) of a vector env of the same size and
        scenario. The env then holds and steps the given objects: :meth:`restore` copies them first."""
        if set(saved) != {"batch", "rngs", "autoreset"} or len(saved["rngs"]) != self.num_envs:
            raise ValueError(f"vector env state: expected batch, rngs and autoreset for {self.num_envs} sub-envs")
        self._batch.load_state_dict(saved["batch"])
        self._rngs = list(saved["rngs"])
        self._autoreset = np.asarray(saved["autoreset"], dtype=bool).copy()

    # ------------------------------------------------------------------ helpers
    def _seed_list(self, seed: int | list[int | None] | None) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed: a list of seeds must have num_envs = {self.num_envs} entries, got {len(seeds)}")
        return seeds

    def _info(self, mask: np.ndarray | None) -> dict[str, Any]:
        """The vector info, present (``_key`` True) for the sub-envs in ``mask`` (None: all); the same
        keys at reset and step."""
        b = self._batch
        info: dict[str, Any] = {}
        if not self.info_keys:
            return info
        # No copies: the core writes each step's blocks anew and never into a block someone
        # still holds (FarmState.new_blocks), and the farm arrays and reward terms are new
        # arrays every step, so these views keep their values after later steps. The masks
        # are the rows of one new block (one allocation, no row shared between keys).
        keys = self.info_keys
        masks = np.ones((len(keys), self.num_envs), bool)
        if mask is not None:
            masks[:] = mask
        values, terms = b.info_arrays(), b.reward_terms
        for key, mask_key, row in zip(keys, self._info_mask_keys, masks):
            info[key] = values[key] if key in values else terms[key]
            info[mask_key] = row
        return info

    def _check_info_keys(self, keys: Sequence[str] | None) -> tuple[str, ...]:
        """The info entries to return: all (None) or the given ones, each an info key of this env."""
        every = INFO_KEYS + self._batch.reward_keys
        if keys is None:
            return every
        if isinstance(keys, str):
            raise ValueError(f"info_keys: expected a sequence of keys, got the string {keys!r}")
        keys = tuple(keys)
        unknown = [k for k in keys if k not in every]
        if unknown:
            raise ValueError(f"info_keys: unknown {unknown}; the keys are {', '.join(every)}")
        return keys

    def _record(self) -> None:
        b = self._batch
        self._history.append((b.time_grid_s[b.steps], b.farm_reference_now_w.copy(), b.farm_power_w.copy()))

    def _history_of(self, i: int) -> list[tuple[float, float, float]]:
        if self._history is None:
            return []
        rows = [(t[i], r[i], p[i]) for t, r, p in self._history]
        # keep only the current episode: time must be increasing up to the end
        for k in range(len(rows) - 1, 0, -1):
            if rows[k][0] <= rows[k - 1][0]:
                return rows[k:]
        return rows


def _resolve_all(scenario: Any, sim: SimParams | None, overrides: dict[str, Any],
                 num_envs: int) -> tuple[Scenario | list[Scenario], SimParams]:
    """The base scenario (or one per sub-env, each distinct entry loaded once) and the simulation parameters."""
    if isinstance(scenario, (str, Scenario)) or not isinstance(scenario, Sequence):
        return resolve(scenario, sim, overrides)
    entries = list(scenario)
    if not entries:
        raise ValueError("scenario: an empty list; give a scenario or one per sub-env")
    loaded: dict[Any, Scenario] = {}
    bases = []
    for entry in entries:
        key = entry if isinstance(entry, str) else id(entry)
        if key not in loaded:
            loaded[key], sim = resolve(entry, sim, overrides)
        bases.append(loaded[key])
    return bases, sim


def batch_nbytes(num_envs: int, bases: Scenario | Sequence[Scenario], sim: SimParams | None = None) -> int:
    """Bytes of a batch of ``num_envs`` farms of ``bases`` (one scenario for all, or one per farm): core state,
    reference rows and SCADA buffers, from their shapes (nothing is allocated; a batch of several scenarios is
    sized by the largest of each, as the core's buffers are); ``sim`` defaults to the first scenario's."""
    distinct = [bases] if isinstance(bases, Scenario) else list({id(b): b for b in bases}.values())
    if sim is None:
        distinct[0], sim = resolve(distinct[0], None, {})
    base = distinct[0]
    speeds, flucts = [], []
    for b in distinct:
        rnd = b.randomize
        speeds += rnd.wind_speed_m_s if rnd is not None and rnd.wind_speed_m_s is not None else (b.wind.wind_speed_m_s,)
        flucts += (rnd.fluctuation_intensity if rnd is not None and rnd.fluctuation_intensity is not None
                   else (b.wind.fluctuation_intensity,))
    episode_s = max(b.episode_s for b in distinct)
    nbytes = layout_nbytes(num_envs, base.layout.xy_m(), episode_s, min(speeds), fluctuations=max(flucts) > 0,
                           wake_turbulence=sim.wake.wake_turbulence_gain > 0)
    nbytes += num_envs * (max(b.n_steps for b in distinct) + 1) * 8  # each sub-env's farm reference
    nbytes += num_envs * max(Scada.nbytes_per_farm(b.measurement, b.n_turbines, sim.control_dt_s) for b in distinct)
    return nbytes


def _check_batch_memory(num_envs: int, bases: Scenario | Sequence[Scenario], sim: SimParams) -> None:
    """Refuse, before anything is allocated, a batch whose core state, reference rows and SCADA
    buffers (:func:`batch_nbytes`) would exceed the allowed share of available memory (:func:`apc_env.core.check_memory`)."""
    if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        return  # EpisodeBatch names the problem
    first = bases if isinstance(bases, Scenario) else bases[0]
    episode_s = first.episode_s if isinstance(bases, Scenario) else max(b.episode_s for b in bases)
    check_memory(batch_nbytes(num_envs, bases, sim),
                 f"a vector env of {num_envs} farms of {first.n_turbines} turbines and {episode_s:g} s")




def _masked(info: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
    """A copy of a vector info whose ``_key`` masks are restricted to ``mask``."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_"):
            out[key] = value & mask
        else:
            out[key] = value.copy()
    return out


def _merge_rows(info: dict[str, Any], fresh: dict[str, Any], rows: np.ndarray) -> dict[str, Any]:
    """``info`` with the rows ``rows`` of every entry replaced by ``fresh`` (reset info, same keys)."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_"):
            continue
        v = value.copy()
        v[rows] = fresh[key][rows]
        out[key], out["_" + key] = v, info["_" + key]
    return out


def parse_autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """``mode`` as an ``AutoresetMode``: the enum itself, or its name or value as a string in any
    case, with or without underscores (``"next_step"``, ``"NEXT_STEP"``, ``"NextStep"``)."""
    if isinstance(mode, AutoresetMode):
        return mode
    if isinstance(mode, str):
        key = mode.replace("_", "").replace("-", "").lower()
        for member in AutoresetMode:
            if key == member.name.replace("_", "").lower():
                return member
    valid = ", ".join(repr(m.name.lower()) for m in AutoresetMode)
    raise ValueError(f"autoreset_mode: expected a gymnasium.vector.AutoresetMode or one of {valid}, got {mode!r}")
