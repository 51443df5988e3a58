"""The RT driver through random sequences of modes, commands, faults, stalls, restarts and
stops (tests/rt_machine.py says what holds at every step). A bounded example count here;
tests/benchmarks/bench_rt_stateful.py runs the same machine far longer, seeded."""

from hypothesis import HealthCheck, settings

from rt_machine import RtDriverMachine

TestRtDriverMachine = RtDriverMachine.TestCase
# derandomized: the suite tries the same examples every run (a gate that passes or fails
# for the code, not for the draw); bench_rt_stateful.py searches with other seeds
TestRtDriverMachine.settings = settings(
    max_examples=30, stateful_step_count=25, deadline=None, derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
