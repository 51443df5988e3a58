"""Python's cyclic garbage collector, run by the RT loop itself, between cycles.

Left to itself, the collector runs whenever allocations outnumber frees by a threshold, in
whichever thread allocates: in the middle of a cycle of the 1 kHz loop, for as long as a
full collection takes. Disabled outright, reference cycles made by the other threads
(Zenoh callbacks, the publisher, logging) would never be freed: a leak, under
``mlockall``.

So the loop runs it (``gc: manual``), on a schedule shaped like CPython's own: the objects
made during start-up are frozen (never scanned again), the young generation is collected
every :data:`YOUNG_EVERY` cycles, the middle one every :data:`MIDDLE_EVERY` young passes and
the old one every :data:`OLD_EVERY` middle passes (at 1 kHz: every 1 s, 10 s and 100 s).
Each pass runs right after a cycle, in the loop's slack, and is timed; a pass longer than
the slack shows as an overrun of the loop timer, and :meth:`Collector.summary` names the
longest of each generation. (The GIL makes a collection in another thread no better: the
loop would wait for it all the same.)
"""

from __future__ import annotations

import gc
import time

YOUNG_EVERY = 1000  # cycles
MIDDLE_EVERY = 10  # young passes
OLD_EVERY = 10  # middle passes


class Collector:
    """The loop counts its own cycles (one increment, as before) and calls :meth:`due`
    every :attr:`every` cycles; :meth:`due` picks the generation."""

    def __init__(self, every: int = YOUNG_EVERY, middle_every: int = MIDDLE_EVERY,
                 old_every: int = OLD_EVERY) -> None:
        self.every = every  # cycles between passes
        self.middle_every = middle_every
        self.old_every = old_every
        self._passes = 0
        self.count = [0, 0, 0]  # passes of each generation
        self.max_us = [0.0, 0.0, 0.0]
        self.freed = 0  # unreachable objects found
        self._was_enabled = True

    def start(self) -> None:
        """Freeze what exists now and take the collector off the allocating threads."""
        self._was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()

    def stop(self) -> None:
        if self._was_enabled:
            gc.enable()

    def due(self) -> None:
        """The pass due now: young, or every ``middle_every`` passes the middle generation,
        or every ``middle_every * old_every`` the old one."""
        self._passes += 1
        generation = 0
        if self._passes % self.middle_every == 0:
            generation = 1
            if self._passes % (self.middle_every * self.old_every) == 0:
                generation = 2
                self._passes = 0
        self.collect(generation)

    def collect(self, generation: int) -> int:
        t0 = time.perf_counter()
        found = gc.collect(generation)
        us = (time.perf_counter() - t0) * 1e6
        self.count[generation] += 1
        self.max_us[generation] = max(self.max_us[generation], us)
        self.freed += found
        return found

    def summary(self) -> str:
        return ", ".join(f"gen{g} {n} (longest {m:.0f} us)" for g, (n, m) in
                         enumerate(zip(self.count, self.max_us))) + \
            f"; {self.freed} unreachable freed"
