"""How many of numba's threads each compiled kernel call runs on: the one owner of that rule.

``SimParams.num_threads`` is ``"auto"`` (the default: a measured rule) or a whole number (1:
serial; n: n threads whenever the batch has at least n farms). numba's parallel loops end at a
barrier, so on a machine whose cores are busy with other work a descheduled thread holds up
every step (the 1024-farm vector env ran 0.06 x serial beside one spinning process per core),
while on idle cores two threads ran it 1.2-1.6 x serial. Which of the two a machine is can change
at any moment, so ``"auto"`` does not guess from the load average: it reads what the other
processes ran on the cores over the last tenth of a second (:class:`CoreMonitor`), and it times
the calls.

The rule (:class:`ThreadChooser`), one mode for all the kernels of a model (the control step,
the wake tick, the env's adapters: they read each other's arrays, so a kernel run serial after a
threaded one first pulls half the farms' data back from the other core, and kernels judged one by
one misjudged each other), in the main thread of the process that owns numba's threads only:

- a batch of fewer than :data:`AUTO_MIN_FARMS` farms always runs serial (threads did not pay
  there: 0.70-1.04 x serial at 16-128 farms, docs/speed.md), and starts no thread;
- threads run only while the other processes used less than :data:`OTHERS_BELOW_CORES` of a core
  beyond the ones the threads leave them, over a span of :data:`LOAD_INTERVAL_S` to
  :data:`LOAD_STALE_S` (/proc/stat's busy time of this process's cores less this process's own
  CPU time); when one starts, the next reading ends threads, and where there is no /proc/stat
  (not Linux) ``"auto"`` is serial. The timed calls alone found a busy machine only by slow
  threaded calls: probes beside busy cores cost 2-10 % of the bench's short windows;
- otherwise the calls run serial and are timed; each kernel's serial time is the median of its
  last :data:`SERIAL_SAMPLES` calls. Now and then the next :data:`PROBE_CALLS` calls run
  threaded: a probe. Threads are kept only if the probe's second half (in the first, threads
  wake and the data moves to the other core) took less than :data:`KEEP_BELOW` of what its
  kernels take serial; a second call over :data:`ABORT_ABOVE` x serial within
  :data:`STRIKE_WINDOW` threaded calls (busy cores) ends the probe at once. Each failed probe
  doubles the wall time until the next one in this process (:class:`ProbeClock`, from
  :data:`FIRST_WAIT_S` to :data:`MAX_WAIT_S`), so on a machine that stays busy the probes cost
  under a thousandth of the time;
- while threaded, every call is timed too, against its kernel's serial time: when the running
  sums of the two (over about the last :data:`REFRESH_CALLS` calls) cross, the model goes back
  to serial and the wait doubles, as for a failed probe. A call counts in them as at most
  :data:`CLIP_ABOVE` x serial, so a stall of the machine (serial calls on idle cores of this
  VM show them too) or a burst of a few slow calls costs the threads little of their lead,
  while cores taken for good (every call 15 x serial) end them within a dozen calls; another
  process taking a core ends them sooner, at the monitor's next reading. The sums judge every
  threaded call but for :data:`GRACE_CALLS` calls after a reset or a refresh, whose first
  threaded calls place the data again (there, as in probes, a second strike ends them). A
  serial refresh every :data:`REFRESH_CALLS` calls (each kernel's second serial call timed)
  keeps the serial times current, and only threads that lasted that long
  halve the wait. So on cores that are busy now and then, where threads win a probe and lose
  soon after, the probes grow rarer too.

Threads never change a bit (farms are independent), so the rule changes only the time. Its
cost is two clock reads and a few comparisons a call, and a 50 us read of /proc/stat every tenth
of a second while a batch of 128 farms or more steps.
"""

from __future__ import annotations

import os
import statistics
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numba

from .slabs import call_threaded, parallel_tasks

AUTO = "auto"
"""``SimParams.num_threads`` for the measured rule, the default (1 runs serial, a larger number fixes the count)."""

AUTO_MIN_FARMS = 128
"""The smallest batch ``"auto"`` tries threads on. Measured on the 2-core machine, vector env,
quiet: 2 threads ran 0.70 x serial at 16 farms, 0.88 x at 64, 1.04 x at 128, 1.25 x at 256 and
1.64 x at 1024. Below it no thread pool is started at all."""

FIRST_PROBE = 8
"""Serial calls of a kernel timed before it probes or is judged: the serial time a probe is held to."""
FIRST_WAIT_S = 1.0
"""Wall time after a failed probe before the next one in this process; doubled by each failure."""
MAX_WAIT_S = 30.0
"""The longest wait between probes: on a machine that stays busy a probe (a threaded call beside
busy cores, 2-10 ms at 1024 farms) then costs under a thousandth of the time."""
KEEP_BELOW = 0.9
"""Threads are kept when a probe's counted calls took less than this fraction of their serial time."""
PROBE_CALLS = 40
"""Threaded calls a probe makes, of any kernel (the env's step makes two or three: control, adapters,
now and then the wake tick); only the second half is counted: the first threaded calls after serial
ones wake the pool and the idle core and move the farms' data (at 1024 farms the adapters ran
2.3 x serial in the first call, 0.85-0.95 x in the next ten, 0.55 x once settled; a probe of 12
calls kept threads in some runs and not in others)."""
GRACE_CALLS = PROBE_CALLS // 2
"""Threaded calls the running sums do not judge after a serial refresh or a reset, for the same reason
(only the strikes count): a new env's first threaded calls, unjudged, dropped threads that ran
1.6 x serial once settled."""
ABORT_ABOVE = 3.0
"""A probe's (or a grace call's) threaded call slower than this many times serial (per farm) is a
strike: the second within :data:`STRIKE_WINDOW` threaded calls fails the probe at once (or ends
threads). In a probe's sum a call counts as at most this many times serial."""
STRIKE_WINDOW = 8
"""The threaded calls within which a second strike counts. One slow call is a stall: serial calls on
idle cores of the 2-core VM showed them too (0.07-1.6 % of calls over 3 x their median, up to 90 x).
Taken cores make every call slow, so a probe there costs one slow call more than at the first."""
REFRESH_CALLS = 256
"""While threaded, a serial refresh this often keeps the serial time current: two serial calls, the
second timed (the first moves the farms' data back to one core)."""
SERIAL_SAMPLES = 8
"""The serial time is the median of this many recent serial calls: the first calls after a reset
ran up to 7 x the later ones, and a running average started from them let threads that ran
2.5 x serial pass for faster."""
_SMOOTHING = 0.004
"""While threaded, the running sums keep 1 - this of their past at each call (a memory of about 250
calls). With 0.03 (about 33 calls), each call counted whole, one stall of 15-20 x in threaded calls
that ran 0.57-0.86 x serial crossed the sums: on the idle 2-core VM, in 15 s runs of the 1024-farm
vector env, ``"auto"`` then ran threaded 0-26 % of its calls (1.40-1.82 M farm steps/s), against 62-91 %
(1.67-2.12 M) with this memory and :data:`CLIP_ABOVE`; serial ran 1.30-1.64 M, 2 threads fixed 1.99-2.28 M
(the four alternated, three rounds: docs/speed.md)."""
CLIP_ABOVE = 10.0
"""While threaded, a call counts in the running sums as at most this many times serial: a stall of the
machine moves them little, cores taken for good (every call slow) still cross them within a dozen calls."""
GOMP_SPINCOUNT = "30000"
"""How long numba's OpenMP workers spin after a parallel loop before they sleep, set (only if unset)
for the call in which numba starts its pool, and removed after it. libgomp's default, 300,000, spun about 10 ms of a core after
every probe here, taken from whatever else runs on a busy machine; 30,000 spun 0.9 ms and kept
the threaded step's speed (447 against 448 us at 1024 farms on idle cores; 0: 630 us)."""


OTHERS_BELOW_CORES = 0.5
"""Threads may run only while the other processes used less than this many cores beyond those the
threads leave them (on 2 cores and 2 threads: under half a core). One CPU-bound process beside
us reads as about 1 core, two as about 1.3 (they share the cores with us); an idle machine reads
0-0.1 (:class:`CoreMonitor`)."""
LOAD_INTERVAL_S = 0.1
"""The shortest span between two readings of the cores' use (/proc/stat counts in 10 ms ticks: a
tenth of a second reads a core to about 0.1)."""
LOAD_STALE_S = 1.0
"""The longest span a reading of the cores' use is trusted over, and for: a reading older than this
(the machine may have changed) is replaced, and threads wait for the next one. A reset of 1024
farms takes about 0.6 s, and its span is the one a new env's first probe is judged on."""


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
        """Threads paid for a whole stretch of :data:`REFRESH_CALLS` calls: the next failure waits half as long."""
        self.wait_s = 0.5 * self.wait_s


PROBE_CLOCK = ProbeClock()
"""This process's probe clock (threads are per process: numba's pool is)."""


def _busy_reader() -> Callable[[], float] | None:
    """A reader of the CPU seconds the cores this process may run on have been busy (Linux's
    /proc/stat: user, nice, system, irq, softirq and steal, the last being time a hypervisor gave
    to another machine), or None where there is no /proc/stat to read."""
    try:
        cores = {f"cpu{c}" for c in os.sched_getaffinity(0)}
        tick_s = 1.0 / os.sysconf("SC_CLK_TCK")
    except (AttributeError, OSError, ValueError):
        return None

    def read() -> float:
        busy = 0
        with open("/proc/stat", "rb") as f:
            for line in f:
                if not line.startswith(b"cpu"):
                    break
                fields = line.split()
                if fields[0].decode() in cores:
                    busy += sum(int(x) for x in fields[1:4]) + sum(int(x) for x in fields[6:9])
        return busy * tick_s

    try:
        read()
    except (OSError, ValueError, IndexError):
        return None
    return read


class CoreMonitor:
    """How many cores the other processes of the machine used of late: the busy time of this process's
    cores (:func:`_busy_reader`) less this process's own CPU time (all its threads), over the span
    between two readings of at least :data:`LOAD_INTERVAL_S`. One per process: the machine is
    shared by every model. ``read_busy_s`` None: no such reading here (not Linux), and ``"auto"``
    runs serial, since without it a busy machine would be found only by slow threaded calls."""

    def __init__(self, read_busy_s: Callable[[], float] | None, cpu_time_s: Callable[[], float] = time.process_time,
                 cores: int | None = None) -> None:
        self._read, self._cpu = read_busy_s, cpu_time_s
        self.cores = len(os.sched_getaffinity(0)) if cores is None and hasattr(os, "sched_getaffinity") else (cores or 1)
        self._last: tuple[float, float, float] | None = None  # (time, busy s, own CPU s) of the last reading
        self._others: tuple[float, float] | None = None  # (time, cores) of the last span

    def others_cores(self, now_s: float) -> float | None:
        """The cores the other processes used over the last span, None if there is no fresh one yet
        (a reading is taken now, the answer comes with the next)."""
        if self._read is None:
            return None
        last = self._last
        if last is None or now_s - last[0] >= LOAD_INTERVAL_S:
            busy_s, cpu_s = self._read(), self._cpu()
            if last is not None and now_s - last[0] <= LOAD_STALE_S:
                self._others = (now_s, ((busy_s - last[1]) - (cpu_s - last[2])) / (now_s - last[0]))
            self._last = (now_s, busy_s, cpu_s)
        if self._others is None or now_s - self._others[0] > LOAD_STALE_S:
            return None
        return self._others[1]

    def free_for(self, threads: int, now_s: float) -> bool:
        """Whether ``threads`` threads would find their cores free: the others used fewer than the
        cores the threads leave them, plus :data:`OTHERS_BELOW_CORES`."""
        others = self.others_cores(now_s)
        return others is not None and others < self.cores - threads + OTHERS_BELOW_CORES


CORE_MONITOR = CoreMonitor(_busy_reader())
"""This process's monitor of the cores (its readings are taken on :func:`time.perf_counter`)."""


class _Serial:
    """A kernel's recent serial times per farm and their median (a cold first call, or one cut short
    by the scheduler, moves it little)."""

    def __init__(self) -> None:
        self.samples: deque[float] = deque(maxlen=SERIAL_SAMPLES)
        self._median_s: float | None = 0.0

    def record(self, per_farm_s: float) -> None:
        self.samples.append(per_farm_s)
        self._median_s = None  # taken when a threaded call is judged: a serial run pays no sort a call

    @property
    def median_s(self) -> float:
        if self._median_s is None:
            self._median_s = float(statistics.median(self.samples))
        return self._median_s


@dataclass
class _Mode:
    """What the rule knows of one model's kernels: the mode and the running sums that judge it."""

    threaded: bool = False
    probe_left: int = 0  # threaded calls left in the running probe
    counted_s: float = 0.0  # threaded time of the calls counted (probe, or running while threaded)
    serial_equiv_s: float = 0.0  # what the same calls take serial, by their kernels' medians
    first_done: set = field(default_factory=set)  # kernels that made their first serial call of a refresh
    grace_left: int = 0  # threaded calls not judged (but for a call over ABORT_ABOVE x serial) after a new start
    placed: set = field(default_factory=set)  # kernels whose first threaded call since a new start has run
    countdown: int = REFRESH_CALLS  # threaded calls until the next serial refresh
    refresh_left: int = 0  # serial calls left in the running refresh
    since_strike: int = STRIKE_WINDOW  # threaded calls judged since the last strike (the window: none)


class ThreadChooser:
    """Runs each kernel call serial or threaded by ``num_threads`` (a whole number, or ``"auto"``: the
    measured rule of this module). ``timer`` and ``allowed`` are the clock and the
    :func:`threads_allowed` test (replaced in the rule's tests)."""

    def __init__(self, num_threads: int | str, *, timer: Callable[[], float] = time.perf_counter,
                 allowed: Callable[[], bool] = threads_allowed, clock: ProbeClock | None = None,
                 monitor: CoreMonitor | None = None) -> None:
        check_num_threads(num_threads)
        self.auto = num_threads == AUTO
        self.num_threads = pool_size() if self.auto else int(num_threads)
        self._timer, self._allowed = timer, allowed
        self._clock = PROBE_CLOCK if clock is None else clock
        self._monitor = CORE_MONITOR if monitor is None else monitor
        self._serial: dict[str, _Serial] = {}
        self._mode = _Mode()
        self.calls = {"serial": 0, "threaded": 0}  # how the calls ran (the bench's busy rows report it)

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
        times = self._serial.get(family)
        if times is None:
            times = self._serial[family] = _Serial()
        start = self._timer()
        threaded = self._pick(times, start)
        spin = threaded and not self._clock.warm and "GOMP_SPINCOUNT" not in os.environ
        if spin:  # numba's pool may start in this call: libgomp reads the setting as it loads
            os.environ["GOMP_SPINCOUNT"] = GOMP_SPINCOUNT
        try:
            out = self._call(self.num_threads if threaded else 1, serial, parallel, args, tasks)
        finally:
            if spin:  # not left to the processes started later (torch's own libgomp reads it too)
                del os.environ["GOMP_SPINCOUNT"]
        end = self._timer()
        if threaded and id(parallel) not in self._clock.warm:  # its first call (loads it, may start the pool): not judged
            self._clock.warm.add(id(parallel))
        else:
            self._judge(family, times, threaded, (end - start) / n_farms, end)
        return out

    def threaded(self, family: str | None = None) -> bool:
        """Whether the kernels run threaded now under ``"auto"`` (False before any call of ``family``, if named)."""
        return self._mode.threaded and (family is None or family in self._serial)

    def _call(self, threads: int, serial: Callable[..., Any], parallel: Callable[..., Any], args: tuple,
              tasks: bool) -> Any:
        if threads < 2:
            self.calls["serial"] += 1
            return serial(*args)
        self.calls["threaded"] += 1
        return call_threaded(threads, parallel, *args, *((parallel_tasks(threads),) if tasks else ()))

    def _pick(self, times: _Serial, now_s: float) -> bool:
        """Whether this call runs threaded: the mode, except a probe (serial) or a refresh (threaded) when due."""
        mode = self._mode
        free = self._monitor.free_for(self.num_threads, now_s)  # every call: keeps the readings a span apart
        if mode.threaded:
            if not free:  # another process took a core
                mode.threaded = False
                return False
            if mode.refresh_left == 0:
                mode.countdown -= 1
                if mode.countdown <= 0:
                    mode.refresh_left, mode.first_done = 2 * len(self._serial), set()
            return mode.refresh_left == 0
        if mode.probe_left > 0:
            return True
        if free and len(times.samples) >= FIRST_PROBE and self._clock.due(now_s):
            mode.probe_left, mode.counted_s, mode.serial_equiv_s = PROBE_CALLS, 0.0, 0.0
            return True
        return False

    def _judge(self, family: str, times: _Serial, threaded: bool, per_farm_s: float, now_s: float) -> None:
        """Update the times with a call's time per farm and keep, drop or try threads."""
        mode = self._mode
        if not threaded:
            if mode.threaded:
                self._refreshed(family, times, per_farm_s)
            else:
                times.record(per_farm_s)
            return
        known = len(times.samples) >= FIRST_PROBE  # a kernel without its serial times is not judged
        if mode.threaded and family not in mode.placed:  # its first threaded call on new arrays: page faults
            mode.placed.add(family)
            return
        if known:
            mode.since_strike += 1  # every judged threaded call moves the strikes' window
        judged = mode.threaded and mode.grace_left == 0
        if known and not judged and self._second_strike(per_farm_s, times.median_s):  # taken cores, not a stall
            self._drop(now_s)
            return
        clip = CLIP_ABOVE if mode.threaded else ABORT_ABOVE  # a stall counts as at most this many times serial
        counted_s = min(per_farm_s, clip * times.median_s) if known else per_farm_s
        if mode.threaded:
            if mode.grace_left > 0:
                mode.grace_left -= 1
            elif known:
                mode.counted_s = (1.0 - _SMOOTHING) * mode.counted_s + counted_s  # sums that forget
                mode.serial_equiv_s = (1.0 - _SMOOTHING) * mode.serial_equiv_s + times.median_s
                if mode.counted_s > mode.serial_equiv_s:
                    self._drop(now_s)
            return
        if known and mode.probe_left <= PROBE_CALLS // 2:
            mode.counted_s += counted_s
            mode.serial_equiv_s += times.median_s
        mode.probe_left -= 1
        if mode.probe_left > 0:
            return
        if mode.serial_equiv_s > 0.0 and mode.counted_s < KEEP_BELOW * mode.serial_equiv_s:  # a probe that pays
            mode.threaded, mode.countdown, mode.placed = True, REFRESH_CALLS, set(self._serial)
        else:
            self._drop(now_s)

    def _refreshed(self, family: str, times: _Serial, per_farm_s: float) -> None:
        """A serial call of a refresh: each kernel's first moves the data back to one core (not recorded)."""
        mode = self._mode
        if family in mode.first_done:
            times.record(per_farm_s)
        mode.first_done.add(family)
        mode.refresh_left -= 1
        if mode.refresh_left <= 0:  # threads lasted a whole stretch; each kernel's next threaded call moves the data again
            mode.refresh_left, mode.countdown, mode.grace_left, mode.placed = 0, REFRESH_CALLS, GRACE_CALLS, set()
            self._clock.paid()

    def restart(self) -> None:
        """New arrays (a reset): each kernel's first threaded call on them faults their pages in (it ran
        10 x serial at 1024 farms) and is not judged at all, and the next :data:`GRACE_CALLS` threaded
        calls only by the :data:`ABORT_ABOVE` rule. A reading of the cores' use is taken (when due):
        the span over the reset is the one the first probe is judged on, not one after it."""
        self._mode.grace_left, self._mode.placed = GRACE_CALLS, set()
        if self.auto:
            self._monitor.others_cores(self._timer())

    def _second_strike(self, per_farm_s: float, serial_s: float) -> bool:
        """Whether a probe's or a grace call's threaded call is a second strike: over :data:`ABORT_ABOVE` x serial,
        with another within :data:`STRIKE_WINDOW` threaded calls (one alone is a stall, which serial calls show too)."""
        mode = self._mode
        if per_farm_s <= ABORT_ABOVE * serial_s:
            return False
        second = mode.since_strike <= STRIKE_WINDOW
        mode.since_strike = 0
        return second

    def _drop(self, now_s: float) -> None:
        """A failed probe, or threads slower than serial of late: serial, and the next probe waits longer."""
        self._mode.threaded, self._mode.probe_left, self._mode.since_strike = False, 0, STRIKE_WINDOW
        self._clock.failed(now_s)
