"""How many of numba's threads each compiled kernel call runs on: the one owner of that rule.

``SimParams.num_threads`` is a whole number (1: serial; n: n threads whenever the batch has at
least n farms) or ``"auto"``, the default: a measured rule. numba's parallel loops end at a
barrier, so on a machine whose cores are busy with other work a descheduled thread holds up
every step (the 1024-farm vector env ran 0.06 x serial beside one spinning process per core),
while on idle cores two threads ran it 1.5-1.6 x serial. Which of the two a machine is can change
at any moment, so ``"auto"`` does not guess from the load average: it times the calls.

The rule (:class:`ThreadChooser`), per kernel family (the control step, the wake tick, the env's
adapters), in the main thread of the process that owns numba's threads only:

- a batch of fewer than :data:`AUTO_MIN_FARMS` farms always runs serial (threads did not pay
  there: 0.70-1.04 x serial at 16-128 farms, docs/speed.md), and starts no thread;
- otherwise the calls run serial and are timed, and now and then :data:`PROBE_CALLS` calls run
  threaded: a probe. Threads are kept only if the fastest of them ran a farm in less than
  :data:`KEEP_BELOW` of the serial time (the first threaded call after serial ones wakes the
  pool and moves half the farms' data to the other core: at 1024 farms it ran 1.1-1.6 x serial
  where the next ran 0.6 x), and a probe whose call takes over :data:`ABORT_ABOVE` x serial
  (a busy core) ends at once. Each failed probe doubles the wall time until the next probe in this process
  (:class:`ProbeClock`, from :data:`FIRST_WAIT_S` to :data:`MAX_WAIT_S`), so on a machine that
  stays busy the probes cost under a thousandth of the time;
- while threaded, every call is timed too, and when the running average of the threaded calls'
  time per farm exceeds the serial time the family goes back to serial (one call 15 x slower
  than usual, as beside a busy core, is enough; a passing hiccup of twice is not); one serial
  call every :data:`REFRESH_CALLS` keeps that serial time current.

Threads never change a bit (farms are independent), so the rule changes only the time. Its
cost is two clock reads and a few comparisons a call.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import numba

from .slabs import call_threaded, parallel_tasks

AUTO = "auto"
"""``SimParams.num_threads`` for the measured rule (the default)."""

AUTO_MIN_FARMS = 128
"""The smallest batch ``"auto"`` tries threads on. Measured on the 2-core machine, vector env,
quiet: 2 threads ran 0.70 x serial at 16 farms, 0.88 x at 64, 1.04 x at 128, 1.25 x at 256 and
1.64 x at 1024. Below it no thread pool is started at all."""

FIRST_PROBE = 8
"""Serial calls of a family timed before its first probe: the serial time a probe is held to."""
FIRST_WAIT_S = 0.25
"""Wall time after a failed probe before the next one in this process; doubled by each failure."""
MAX_WAIT_S = 30.0
"""The longest wait between probes: on a machine that stays busy a probe (a threaded call beside
busy cores, about 10 ms at 1024 farms) then costs under a thousandth of the time."""
KEEP_BELOW = 0.9
"""Threads are kept when a probe's fastest time per farm is below this fraction of the serial time."""
PROBE_CALLS = 3
"""Threaded calls a probe makes."""
ABORT_ABOVE = 3.0
"""A probe call slower than this many times serial (per farm) fails the probe at once."""
REFRESH_CALLS = 256
"""While threaded, one serial call this often keeps the serial time current."""
_SMOOTHING = 0.25
"""Weight of the newest time in a family's running average."""


def _smooth(average: float, new: float) -> float:
    """A running average with the newest value weighted :data:`_SMOOTHING`."""
    return average + _SMOOTHING * (new - average)


_THREAD_OWNER: list[int] = []  # the pid that first launched numba's threads


def threads_allowed() -> bool:
    """May this call run a parallel kernel? Main thread, and the process that owns numba's threads.

    Reads numba's configured pool size (``NUMBA_NUM_THREADS``), not ``get_num_threads()``, which
    would start the pool: a serial run never starts numba's threads.
    """
    if numba.config.NUMBA_NUM_THREADS < 2 or threading.current_thread() is not threading.main_thread():
        return False
    if not _THREAD_OWNER:
        _THREAD_OWNER.append(os.getpid())
    return _THREAD_OWNER[0] == os.getpid()


def pool_size() -> int:
    """numba's configured thread pool here (``NUMBA_NUM_THREADS``, read when numba is imported)."""
    return int(numba.config.NUMBA_NUM_THREADS)


def check_num_threads(num_threads: int | str) -> None:
    """ValueError unless ``num_threads`` is ``"auto"`` or at most numba's pool here (``NUMBA_NUM_THREADS``,
    read when numba is imported: all cores unless set)."""
    if num_threads == AUTO:
        return
    pool = pool_size()
    if num_threads > pool:
        raise ValueError(f"num_threads: {num_threads} asked, but numba has {pool} thread(s) here "
                         f"(NUMBA_NUM_THREADS); ask at most {pool}, or set NUMBA_NUM_THREADS before starting Python")


class ProbeClock:
    """When the next probe may run: one clock for every kernel family of every model in a process,
    since whether cores are free is the machine's state, not a kernel's (a new env does not pay
    again the probes that found the machine busy a second ago)."""

    def __init__(self) -> None:
        self.next_s = 0.0
        self.wait_s = 0.0
        self.warm: set[int] = set()  # the parallel kernels called here: a kernel's first call loads it

    def due(self, now_s: float) -> bool:
        return now_s >= self.next_s

    def failed(self, now_s: float) -> None:
        """A probe found threads slower, or threads became slower: wait twice as long as last time."""
        self.wait_s = min(MAX_WAIT_S, max(FIRST_WAIT_S, 2.0 * self.wait_s))
        self.next_s = now_s + self.wait_s

    def paid(self) -> None:
        """A probe found threads faster: the next failure waits half as long."""
        self.wait_s = 0.5 * self.wait_s


PROBE_CLOCK = ProbeClock()
"""This process's probe clock (threads are per process: numba's pool is)."""


@dataclass
class _Family:
    """What the rule knows about one kernel family of one model: its mode and recent times per farm."""

    threaded: bool = False
    serial_s: float | None = None  # running average of a serial call's time per farm
    threaded_s: float = 0.0  # running average of a threaded call's, since threads were last kept
    serial_calls: int = 0
    probe_left: int = 0  # threaded calls left in the running probe
    probe_best_s: float = 0.0  # the fastest of its calls so far, per farm
    countdown: int = REFRESH_CALLS  # threaded calls until the next serial refresh


class ThreadChooser:
    """Runs each kernel call serial or threaded by ``num_threads`` (a whole number, or ``"auto"``: the
    measured rule of this module). ``timer`` and ``allowed`` are the clock and the
    :func:`threads_allowed` test (replaced in the rule's tests)."""

    def __init__(self, num_threads: int | str, *, timer: Callable[[], float] = time.perf_counter,
                 allowed: Callable[[], bool] = threads_allowed, clock: ProbeClock | None = None) -> None:
        check_num_threads(num_threads)
        self.auto = num_threads == AUTO
        self.num_threads = pool_size() if self.auto else int(num_threads)
        self._timer, self._allowed = timer, allowed
        self._clock = PROBE_CLOCK if clock is None else clock
        self._families: dict[str, _Family] = {}

    def fixed_threads(self, n_farms: int) -> int:
        """The threads a call over ``n_farms`` farms runs on under a fixed ``num_threads``: that many when it
        asks for more than one, the batch has at least as many farms and :func:`threads_allowed`; else 1."""
        n = self.num_threads
        return n if 1 < n <= n_farms and self._allowed() else 1

    def run(self, family: str, n_farms: int, serial: Callable[..., Any], parallel: Callable[..., Any],
            *args: Any, tasks: bool = True) -> Any:
        """``serial(*args)`` or, on threads, ``parallel(*args)`` (plus its slab count when ``tasks``);
        returns the kernel's result. ``family`` names the kernel whose times the rule keeps."""
        if not self.auto:
            return self._call(self.fixed_threads(n_farms), serial, parallel, args, tasks)
        if n_farms < max(AUTO_MIN_FARMS, self.num_threads) or self.num_threads < 2 or not self._allowed():
            return serial(*args)
        fam = self._families.setdefault(family, _Family())
        start = self._timer()
        threaded = self._pick(fam, start)
        out = self._call(self.num_threads if threaded else 1, serial, parallel, args, tasks)
        end = self._timer()
        if threaded and id(parallel) not in self._clock.warm:  # its first call (loads it, may start the pool): not judged
            self._clock.warm.add(id(parallel))
        else:
            self._judge(fam, threaded, (end - start) / n_farms, end)
        return out

    def threaded(self, family: str) -> bool:
        """Whether ``family``'s calls run threaded now under ``"auto"`` (False before any call)."""
        fam = self._families.get(family)
        return bool(fam and fam.threaded)

    def _call(self, threads: int, serial: Callable[..., Any], parallel: Callable[..., Any], args: tuple,
              tasks: bool) -> Any:
        if threads < 2:
            return serial(*args)
        return call_threaded(threads, parallel, *args, *((parallel_tasks(threads),) if tasks else ()))

    def _pick(self, fam: _Family, now_s: float) -> bool:
        """Whether this call runs threaded: the family's mode, except a probe (serial) or a refresh (threaded) when due."""
        if fam.threaded:
            fam.countdown -= 1
            return fam.countdown > 0
        if fam.probe_left > 0:
            return True
        if fam.serial_calls >= FIRST_PROBE and self._clock.due(now_s):
            fam.probe_left, fam.probe_best_s = PROBE_CALLS, float("inf")
            return True
        return False

    def _judge(self, fam: _Family, threaded: bool, per_farm_s: float, now_s: float) -> None:
        """Update ``fam`` with a call's time per farm and keep, drop or try threads."""
        if not threaded:
            fam.serial_calls += 1
            fam.serial_s = per_farm_s if fam.serial_s is None else _smooth(fam.serial_s, per_farm_s)
            fam.countdown = REFRESH_CALLS  # after a refresh: threads for another stretch
            return
        assert fam.serial_s is not None  # a family probes after FIRST_PROBE serial calls
        if fam.threaded:
            fam.threaded_s = _smooth(fam.threaded_s, per_farm_s)
            if fam.threaded_s <= fam.serial_s:
                return
        elif per_farm_s <= ABORT_ABOVE * fam.serial_s:
            fam.probe_left -= 1
            fam.probe_best_s = min(fam.probe_best_s, per_farm_s)
            if fam.probe_left > 0:
                return
            if fam.probe_best_s < KEEP_BELOW * fam.serial_s:  # a probe that pays: threads
                fam.threaded, fam.threaded_s = True, fam.probe_best_s
                self._clock.paid()
                return
        fam.threaded, fam.probe_left = False, 0  # a failed probe, or threads slower than serial of late: serial, and wait longer
        self._clock.failed(now_s)
