"""The scaffold of a node's ``work()``: what it declares on its bus and the periodic work it
runs, each released on the way out.

- :class:`Timer` is a node's periodic work (status at a rate, a housekeeping tick) on a
  thread of its own, as rclpy's ``create_timer``.
- :class:`NodeScope` holds a node's declarations as zenoh-python's examples hold one
  (``with session.declare_queryable(key, handler) as queryable:``), for all of them at once:
  an ExitStack that undeclares them in reverse order on exit, even on an error.

A node's ``work()`` is then wiring only::

    with Bus.for_plan(ctx.plan, NAME) as bus, NodeScope(bus) as scope:
        scope.serve(keys.PLAN, service.plan)
        scope.timer(0.5, publish_status, name="status")
        scope.token(keys.ALIVE, component=NAME)
        ctx.stop.wait()
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from typing import Any, Callable

from plem_runtime.bus.keys import KeySpec
from plem_runtime.bus.session import Bus

log = logging.getLogger("plem.node")


#: How often a timer that fails every tick says so again
REPEAT_LOG_S = 10.0


class TickLog:
    """What a periodic callback's failures say: the first at once, then, while it keeps
    failing, at most every :data:`REPEAT_LOG_S` with the count, and once when it works again,
    so that a 100 Hz failure never floods the node's bounded log queue (which drops lines:
    the node's own faults among them). For :class:`Timer` and any other ticking thread."""

    def __init__(self, name: str, logger: logging.Logger | None = None) -> None:
        self.name = name
        self.log = logger or log
        #: ticks whose callback raised, since the start
        self.failures = 0
        self._failing, self._logged_at = False, 0.0

    def run_tick(self, callback: Callable[[int], Any], tick: int) -> None:
        """``callback(tick)``; never raises."""
        try:
            callback(tick)
        except Exception as exc:  # noqa: BLE001 - the next tick runs
            self._failed(exc)
        else:
            if self._failing:
                self._failing = False
                self.log.info("%s works again after %d failed ticks", self.name,
                              self.failures)

    def _failed(self, exc: Exception) -> None:
        self.failures += 1
        now = time.monotonic()
        if not self._failing or now - self._logged_at >= REPEAT_LOG_S:
            again = f" ({self.failures} failed ticks so far)" if self._failing else ""
            self.log.warning("%s failed: %s%s", self.name, exc, again)
            self._logged_at = now
        self._failing = True


class Timer(TickLog):
    """``callback(tick)`` every ``period`` s on a thread of its own, ``tick`` counting the
    calls from 1 (so that "every n-th tick" schedules a slower publication beside a faster
    one). Deadlines are absolute, so the rate does not drift with the callback's cost; a
    tick that comes late (a slow callback, a busy machine) starts the grid again from now
    rather than catching up in a burst. An exception in the callback is logged (once, then
    at most every REPEAT_LOG_S while it keeps failing) and the timer goes on: a failed
    publication must not end a node's status.

    The thread is not a daemon: :meth:`stop` joins it (a daemon thread still inside Zenoh
    when the interpreter exits aborts the process). A thread inherits its creator's
    scheduling, so a node that asks for SCHED_FIFO starts its timers before it does."""

    def __init__(self, period: float, callback: Callable[[int], Any], *, name: str,
                 logger: logging.Logger | None = None) -> None:
        if not period > 0:
            raise ValueError(f"a timer's period is positive, not {period!r}")
        super().__init__(name, logger)
        self.period, self.callback = period, callback
        self._cancelled = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=False)

    def start(self) -> "Timer":
        self._thread.start()
        return self

    def cancel(self) -> None:
        """No tick after the one running (if any); returns at once."""
        self._cancelled.set()

    def stop(self, timeout: float | None = None) -> None:
        """Cancel, and wait for the tick running to end."""
        self._cancelled.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        period, cancelled = self.period, self._cancelled
        deadline = time.monotonic()
        tick = 0
        while not cancelled.is_set():
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                if cancelled.wait(delay):
                    break
            else:  # late: one tick now, and the grid from here
                deadline = time.monotonic()
            tick += 1
            self.run_tick(self.callback, tick)

    def __enter__(self) -> "Timer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class NodeScope(contextlib.ExitStack):
    """A node's declarations on ``bus`` (queryables, subscribers, its liveliness token), its
    timers and any other cleanup (``callback``, ``enter_context``), released in reverse
    order on exit, every one even when another raises.

    The token says the node is up and serving, so it is declared last (:meth:`token`) and
    withdrawn first; then the queryables refuse new requests and those waiting, and the
    handlers still running end (``Bus.stop_serving``: a node's handlers end on its stop
    event); only then is the rest undeclared, so that a request in flight still gets its
    answer. What the scope holds is also the bus's (``Bus.close`` undeclares whatever is
    left)."""

    def __init__(self, bus: Bus, logger: logging.Logger | None = None) -> None:
        super().__init__()
        self.bus = bus
        self.log = logger or log

    def serve(self, spec: KeySpec, handler: Callable[..., Any], **options: Any):
        """``Bus.serve`` (same options), undeclared on exit."""
        return self.enter_context(self.bus.serve(spec, handler, **options))

    def subscribe(self, spec: KeySpec, callback: Callable[[Any], None], **fields: str):
        """``Bus.subscribe``, undeclared on exit."""
        return self.enter_context(self.bus.subscribe(spec, callback, **fields))

    def timer(self, period: float, callback: Callable[[int], Any], *, name: str) -> Timer:
        """A :class:`Timer`, started now and stopped (joined) on exit."""
        return self.enter_context(Timer(period, callback, name=name, logger=self.log))

    def token(self, spec: KeySpec, **fields: str):
        """Declare the liveliness token: withdrawn first on exit, then the queryables stop
        serving (the requests in flight are answered), then the rest in reverse order."""
        self.callback(self.bus.stop_serving)
        return self.enter_context(self.bus.token(spec, **fields))
