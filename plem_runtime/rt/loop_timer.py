"""Fixed-rate loop timing: absolute deadlines, sleep or hybrid sleep-then-spin, and the
real-time settings a process can ask Linux for.

Deadlines are absolute (``t0 + k * period``), so errors never accumulate into drift.

- ``sleep`` sleeps to each deadline. With SCHED_FIFO and a 1 ns timer slack that alone wakes
  within tens of us here (measured p99 17 us, 1.8 % of a core); without, 50-100 us late.
- ``hybrid`` sleeps until ``spin_us`` before the deadline and spins the rest, trading CPU for
  accuracy (150 us of every 1 ms period: 15 % of a core).
- ``adaptive`` is hybrid with a learned spin: it measures how late each sleep wakes, and
  spins only as long as the p99 of that lateness plus :data:`SPIN_MARGIN_NS`, between
  :data:`SPIN_FLOOR_NS` and ``spin_us``, re-estimated every :data:`LEARN_WINDOW` wake-ups
  (a rarer, later wake-up is an overrun the statistics count, not a reason to spin more).

:func:`choose_timing` picks one for ``auto``: spinning at real-time priority starves
everything else on that core, so the loop spins at SCHED_FIFO only on a CPU it is pinned to
(named in the config); at SCHED_FIFO on a shared CPU it sleeps; without SCHED_FIFO (the
scheduler is fair, spinning starves nobody) it spins adaptively.

After a stall (the VM here shows multi-millisecond stalls even in a pure spin loop) the loop
**skips** the missed cycles: it runs one cycle at once, with fresh state, and realigns to the
grid. It never replays a burst of stale cycles at the hardware. Skipped cycles, overruns
(a period above 1.5x nominal) and stalls (above 5 ms) are counted and reported.
"""

from __future__ import annotations

import ctypes
from plem_runtime.libc_handle import libc
import os
import time
from array import array
from typing import Iterable

from plem_runtime.percentiles import percentile, percentiles

STALL_NS = 5_000_000
_monotonic_ns, _sleep = time.monotonic_ns, time.sleep  # (the wake-up path's lookups)
WINDOW = 2000  # periods kept for percentiles
SPIN_FLOOR_NS = 20_000  # adaptive: never spin less than this before a deadline
SPIN_MARGIN_NS = 10_000  # adaptive: spin this much beyond the p99 of the sleep's lateness
LEARN_WINDOW = 1000  # adaptive: wake-ups per re-estimate of the spin (1 s at 1 kHz)


def choose_timing(timing: str, realtime: dict[str, str]) -> tuple[str, str]:
    """``timing`` resolved against what the process got from :func:`apply_realtime`: the
    mode and why."""
    if timing != "auto":
        return timing, "as configured"
    fifo = realtime.get("sched", "").startswith("ok SCHED_FIFO")
    pinned = realtime.get("cpu", "").startswith("ok pinned")
    if fifo and pinned:
        return "adaptive", "SCHED_FIFO on a CPU of its own"
    if fifo:
        return "sleep", "SCHED_FIFO on a shared CPU: spinning would starve the others"
    return "adaptive", "no SCHED_FIFO: a learned spin makes up the late wake-ups"


class LoopTimer:
    def __init__(self, rate_hz: float, *, mode: str = "hybrid", spin_us: float = 150.0,
                 keep_all: bool = False) -> None:
        self.period_ns = int(round(1e9 / rate_hz))
        self.mode = mode
        self.spin_ns = int(spin_us * 1000)
        self.next_deadline = 0
        self.last_wake = 0
        self.cycles = 0
        self.overruns = 0
        self.skipped = 0
        self.stalls = 0
        self.max_error_ns = 0
        self.errors = array("d", [0.0] * WINDOW)  # |period - nominal| in us, ring buffer
        self._idx = 0
        self._overrun_ns = self.period_ns * 3 // 2  # a period above: an overrun (1.5x)
        #: every period error (us), for benchmarks (keep_all), capped at 10 minutes of cycles
        self.all_errors = array("f") if keep_all else None
        self._cap = int(600 * rate_hz)
        self.spin_ceiling_ns = self.spin_ns
        self._late = array("d", [0.0] * LEARN_WINDOW)  # adaptive: how late sleeps woke, ns
        self._late_idx = 0
        self._relearn = False  # adaptive: a full window waits to be turned into a spin

    def set_mode(self, mode: str) -> None:
        """Switch timing mode (before :meth:`start`): ``auto`` is resolved by the caller."""
        self.mode = mode
        self.spin_ns = self.spin_ceiling_ns

    def start(self) -> int:
        now = _monotonic_ns()
        self.next_deadline = now + self.period_ns
        self.last_wake = now
        return now

    def resume(self) -> None:
        """The grid again from now, after a pause the loop chose (the controller manager's
        idle wait): the next :meth:`wait` returns at once, and the pause is no overrun,
        skip or period error."""
        now = _monotonic_ns()
        self.next_deadline = now
        self.last_wake = now - self.period_ns

    def wait(self) -> int:
        """Wait for the next deadline; returns the wake-up time (monotonic ns). (Written for
        the 1 kHz loops' wake-up, where each attribute read is a cache miss: 0.4-0.8 % of a
        core went to its bookkeeping here.)"""
        if self._relearn:  # here, in the slack before the sleep, never inside the spin
            self._retune()
        deadline = self.next_deadline
        now = _monotonic_ns()
        if deadline > now:
            if self.mode == "sleep":
                _sleep((deadline - now) / 1e9)
            else:  # hybrid, adaptive
                wake = deadline - self.spin_ns
                if wake > now:
                    _sleep((wake - now) / 1e9)
                    if self.mode == "adaptive":
                        self._learn(_monotonic_ns() - wake)
                while _monotonic_ns() < deadline:
                    pass
            now = _monotonic_ns()
        nominal = self.period_ns
        period = now - self.last_wake
        self.last_wake = now
        err = period - nominal if period > nominal else nominal - period
        i = self._idx
        self.errors[i] = err / 1000.0
        self._idx = i + 1 if i < WINDOW - 1 else 0
        if err > self.max_error_ns:
            self.max_error_ns = err
        if self.all_errors is not None and len(self.all_errors) < self._cap:
            self.all_errors.append(err / 1000.0)
        if period > self._overrun_ns:
            self.overruns += 1
        if period > STALL_NS:
            self.stalls += 1
        self.cycles += 1
        # next deadline; after a stall, skip the missed cycles and realign to the grid
        nxt = deadline + nominal
        if now >= nxt:
            missed = (now - deadline) // nominal
            self.skipped += missed
            nxt = deadline + (missed + 1) * nominal
        self.next_deadline = nxt
        return now

    def _learn(self, late_ns: int) -> None:
        """Adaptive: the spin follows the p99 of how late the sleeps wake. The sort of a
        full window (about 0.1 ms) runs at the start of the next wait, where the loop has
        slack, not here, between the wake-up and the deadline it is spinning for."""
        self._late[self._late_idx] = late_ns
        self._late_idx += 1
        if self._late_idx == LEARN_WINDOW:
            self._late_idx = 0
            self._relearn = True

    def _retune(self) -> None:
        """The spin from a full window: its p99 plus the margin, within floor and ceiling."""
        self._relearn = False
        p99 = percentile(self._late, 99)
        self.spin_ns = int(min(self.spin_ceiling_ns, max(SPIN_FLOOR_NS, p99 + SPIN_MARGIN_NS)))

    def percentiles(self) -> tuple[float, float, float]:
        """(p50, p99, max) of the period error in us over the window (nearest rank:
        plem_runtime.percentiles)."""
        n = min(self.cycles, WINDOW)
        return percentiles(self.errors[:n] if n < WINDOW else self.errors, (50, 99, 100))


# --- real-time settings ---------------------------------------------------------------------
_PR_SET_TIMERSLACK = 29
_MCL_CURRENT, _MCL_FUTURE = 1, 2


def _libc():
    return libc()


def keep_other_threads_off(cpu: int | Iterable[int] | None) -> list[int]:
    """With the loop pinned to ``cpu``: move every other thread of the process off it (onto
    the other CPUs), so that none competes with the loop there. Returns the threads moved;
    none when nothing is pinned or no other CPU is left."""
    import threading

    pinned = {cpu} if isinstance(cpu, int) else set(cpu or ())
    if not pinned:
        return []
    try:
        allowed = set(os.sched_getaffinity(0)) | set(range(os.cpu_count() or 1))
    except OSError:
        return []
    others = allowed - pinned
    if not others:
        return []
    me = threading.get_native_id()
    moved = []
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return []
    for tid in tids:
        if tid == me:
            continue
        try:
            os.sched_setaffinity(tid, others)
            moved.append(tid)
        except OSError:
            pass
    return moved


#: bytes of stack for each thread a real-time process starts (Python's default is the
#: ulimit's, 8 MiB): mlockall locks every page of every stack, so the RT driver's 11 threads
#: held 150 MB resident and its lock took 26 ms more at start-up; 1 MiB is twice the stack
#: macOS gives a secondary thread, and no thread here recurses deeply in C.
THREAD_STACK = 1 << 20


def small_thread_stacks() -> None:
    """Threads started from now on get THREAD_STACK bytes of stack: call it before a
    process that locks its memory starts any (Zenoh's own threads are Rust's, 2 MiB)."""
    import threading

    threading.stack_size(THREAD_STACK)


def apply_realtime(priority: int, lock_memory: bool,
                   cpu: int | Iterable[int] | None) -> dict[str, str]:
    """Ask for SCHED_FIFO, mlockall, a 1 ns timer slack and a CPU (an int, several, or None
    for any); returns what was got (every entry says 'ok ...' or why not). Call it from the
    loop's thread, after the other threads exist: threads created later inherit SCHED_FIFO."""
    got: dict[str, str] = {}
    libc = _libc()
    if libc.prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0:
        got["timer_slack"] = "ok 1 ns"
    else:
        got["timer_slack"] = f"refused: {os.strerror(ctypes.get_errno())}"
    if lock_memory:
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            got["mlock"] = "ok mlockall"
        else:
            got["mlock"] = f"refused: {os.strerror(ctypes.get_errno())} (LimitMEMLOCK?)"
    else:
        got["mlock"] = "off"
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            got["sched"] = f"ok SCHED_FIFO {priority}"
        except (PermissionError, OSError) as exc:
            got["sched"] = f"refused: {exc.strerror or exc} (needs root or LimitRTPRIO)"
    else:
        got["sched"] = "off (SCHED_OTHER)"
    cpus = {cpu} if isinstance(cpu, int) else set(cpu or ())  # a CPU, or several
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
            got["cpu"] = f"ok pinned to {','.join(map(str, sorted(cpus)))}"
        except OSError as exc:
            got["cpu"] = f"refused: {exc.strerror or exc}"
    else:
        got["cpu"] = "any"
    return got

