"""A bounded outbox: publishes on Zenoh from its own thread, so a control loop never waits.

Some keys publish with congestion control BLOCK, so a publish can wait on a slow network or
subscriber. The loop only appends here and never waits. State samples (joint states,
feedback, diagnostics) go into a bounded queue that drops the oldest when full, and the
drops are counted. Results (``keep=True``) are never dropped.
"""

from __future__ import annotations

import collections
import logging
import threading

log = logging.getLogger("plem.outbox")

#: State samples waiting to be published; beyond this, the oldest are dropped.
STATE_BACKLOG = 1000


class Outbox(threading.Thread):
    def __init__(self, bus, name: str = "outbox", backlog: int = STATE_BACKLOG) -> None:
        super().__init__(name=name, daemon=True)
        self.bus = bus
        self._states: collections.deque = collections.deque(maxlen=backlog)
        self._kept: collections.deque = collections.deque()
        self._wake = threading.Condition()
        self._closed = False
        self.dropped = 0
        self.published = 0

    def put(self, spec, msg, fields: dict | None = None, *, keep: bool = False) -> None:
        """Queue one message; never blocks. ``keep``: a result, never dropped."""
        with self._wake:
            if keep:
                self._kept.append((spec, msg, fields or {}))
            else:
                if len(self._states) == self._states.maxlen:
                    self.dropped += 1
                self._states.append((spec, msg, fields or {}))
            self._wake.notify()

    def pending(self) -> int:
        with self._wake:
            return len(self._states) + len(self._kept)

    def run(self) -> None:
        while True:
            with self._wake:
                while not self._kept and not self._states and not self._closed:
                    self._wake.wait()
                if self._kept:
                    item = self._kept.popleft()
                elif self._states:
                    item = self._states.popleft()
                else:
                    return  # closed and drained
            spec, msg, fields = item
            try:
                self.bus.publish(spec, msg, **fields)
                self.published += 1
            except Exception as exc:  # noqa: BLE001 - a failed publish must not end the outbox
                log.warning("publish failed: %s", exc)

    def stop(self, timeout: float = 5.0) -> None:
        """Publish what is queued (bounded in time), then end."""
        with self._wake:
            self._closed = True
            self._wake.notify()
        self.join(timeout)
        if self.dropped:
            log.warning("%d state sample(s) dropped: publishing could not keep up",
                        self.dropped)
