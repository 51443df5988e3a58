"""The RT loop's garbage collector schedule (``gc: manual``): no pass inside a cycle, and no
reference cycle left behind, whichever thread made it and however long it lived."""

import gc
import threading
import weakref

from plem_runtime.rt.collector import Collector


class Node:
    def __init__(self):
        self.other = self


def aged_cycle(young_passes: int, collector: Collector) -> weakref.ref:
    """A reference cycle made by another thread and held there while the loop's young
    passes run (so it is promoted out of generation 0), then dropped."""
    made, drop = threading.Event(), threading.Event()
    ref = {}

    def other_thread():
        node = Node()
        ref["r"] = weakref.ref(node)
        made.set()
        drop.wait()
        del node

    t = threading.Thread(target=other_thread)
    t.start()
    made.wait()
    for _ in range(young_passes):
        collector.due()
    drop.set()
    t.join()
    return ref["r"]


def test_a_cycle_that_outlived_the_young_pass_is_still_freed():
    collector = Collector(middle_every=3, old_every=2)
    collector.start()
    try:
        assert not gc.isenabled()
        ref = aged_cycle(12, collector)  # promoted to the oldest generation by now
        assert ref() is not None
        for _ in range(3 * 2):  # one full schedule
            collector.due()
        assert ref() is None
        assert collector.count[2] >= 1 and collector.freed >= 1
        assert "gen2" in collector.summary()
    finally:
        collector.stop()
        gc.unfreeze()
    assert gc.isenabled()


def test_young_passes_alone_would_leak_it():
    """The schedule before: generation 0 only, once a second. The same cycle is never
    freed (the test that the one above is not vacuous)."""
    collector = Collector(middle_every=10 ** 9, old_every=10 ** 9)
    collector.start()
    try:
        ref = aged_cycle(2, collector)
        for _ in range(100):
            collector.due()
        assert ref() is not None
        assert collector.count == [102, 0, 0]
    finally:
        collector.stop()
        gc.unfreeze()
        gc.collect()
    assert ref() is None
