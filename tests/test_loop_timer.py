"""The RT loop's timing choices: which mode `auto` picks from what the process got, and how the
adaptive spin follows the measured wake-up lateness (fed here, so nothing depends on this
machine's timing)."""

from plem_runtime.rt.loop_timer import (LEARN_WINDOW, SPIN_FLOOR_NS, SPIN_MARGIN_NS, WINDOW,
                                        LoopTimer, choose_timing)

FIFO = {"sched": "ok SCHED_FIFO 80", "cpu": "any"}
PINNED = {"sched": "ok SCHED_FIFO 80", "cpu": "ok pinned to 1"}
FAIR = {"sched": "refused: Operation not permitted (needs root or LimitRTPRIO)", "cpu": "any"}


def test_auto_spins_at_realtime_priority_only_on_a_cpu_of_its_own():
    assert choose_timing("auto", PINNED)[0] == "adaptive"
    mode, why = choose_timing("auto", FIFO)
    assert mode == "sleep" and "starve" in why
    assert choose_timing("auto", FAIR)[0] == "adaptive"
    assert choose_timing("auto", {**FAIR, "cpu": "ok pinned to 1"})[0] == "adaptive"
    for explicit in ("hybrid", "sleep", "adaptive"):
        assert choose_timing(explicit, FIFO) == (explicit, "as configured")


def test_the_adaptive_spin_learns_the_p99_of_the_lateness_within_floor_and_ceiling():
    t = LoopTimer(1000, mode="adaptive", spin_us=150)
    assert t.spin_ns == 150_000  # starts at the ceiling: safe until it has measured
    for k in range(LEARN_WINDOW):  # lateness 0..49 us, one in a hundred at 120 us
        t._learn(120_000 if k % 100 == 99 else (k % 50) * 1000)
    assert t.spin_ns == 150_000  # not yet: the next wait() retunes, outside the spin
    t.start()
    t.wait()
    # the p99 (nearest rank, plem_runtime.percentiles) is 49 us: 99 % of the wake-ups are no
    # later; the one in a hundred at 120 us is beyond it (the old sorted()[int(n * 0.99)]
    # took the first of those as the p99)
    assert t.spin_ns == 49_000 + SPIN_MARGIN_NS
    for _ in range(LEARN_WINDOW):  # a quiet machine: down to the floor, never below
        t._learn(1000)
    t._retune()
    assert t.spin_ns == SPIN_FLOOR_NS
    for _ in range(LEARN_WINDOW):  # a loaded one: up again, never past the ceiling
        t._learn(400_000)
    t._retune()
    assert t.spin_ns == 150_000


def test_the_reported_period_errors_are_nearest_rank_percentiles():
    t = LoopTimer(1000)
    assert t.percentiles() == (0.0, 0.0, 0.0)  # nothing measured yet
    for k, err in enumerate([7, 3, 10, 1, 5, 9, 2, 8, 4, 6]):  # 1..10 us, as wait() keeps them
        t.errors[k] = err
    t.cycles = 10
    # p50 is 5 us (5 of the 10 do not exceed it; n // 2 said 6), p99 and max are 10 us
    assert t.percentiles() == (5.0, 10.0, 10.0)
    for k in range(WINDOW):  # a full window of 1..2000 us
        t.errors[k] = k + 1
    t.cycles = WINDOW
    assert t.percentiles() == (1000.0, 1980.0, 2000.0)


def test_set_mode_before_start():
    t = LoopTimer(1000, mode="hybrid", spin_us=100)
    t.set_mode("sleep")
    assert t.mode == "sleep"
    t.start()
    t.wait()
    assert t.cycles == 1


def test_a_pause_the_loop_chose_is_no_overrun_once_resumed():
    """The controller manager's idle wait (issue 31): after resume() the next wait returns
    at once (no sleep: its deadline is now), and the pause counts as no overrun or skipped
    cycle; without resume() it counts as both."""
    import time

    for resumed in (True, False):
        t = LoopTimer(1000, mode="sleep")
        t.start()
        t.wait()
        time.sleep(0.02)  # the pause (its accounting is asserted, not its length)
        if resumed:
            t.resume()
            assert t.next_deadline <= time.monotonic_ns()  # due: the cycle runs at once
        t.wait()
        if resumed:
            assert (t.overruns, t.skipped, t.stalls) == (0, 0, 0)
        else:
            assert t.overruns == 1 and t.skipped >= 1
