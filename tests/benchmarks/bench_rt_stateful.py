"""The RT driver's state machine (tests/rt_machine.py), run far longer than the test suite
does, with a seed: random sequences of modes, commands (feasible, NaN, huge, jumps, stale,
torn), backend errors, stalls, driver restarts and stops, every property checked at every
step. Not a test: a search for the sequence the suite's 30 examples did not try.

    python tests/benchmarks/bench_rt_stateful.py                    # 1000 examples, seed 0
    python tests/benchmarks/bench_rt_stateful.py --examples 5000 --seed 7

Prints what the run exercised (how often each property was checked) and, on a failure,
hypothesis's shortest failing sequence; exit code 1 then.
"""

from __future__ import annotations

import argparse
import sys
import time
import unittest
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=40, help="rules per example")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    import logging

    logging.disable(logging.CRITICAL)  # the driver's own fault lines, by the thousand
    from hypothesis import HealthCheck, seed, settings

    import rt_machine

    case = rt_machine.RtDriverMachine.TestCase
    case.settings = settings(max_examples=args.examples, stateful_step_count=args.steps,
                             deadline=None, database=None,
                             suppress_health_check=list(HealthCheck))
    case = seed(args.seed)(case)
    started = time.monotonic()
    result = unittest.TextTestRunner(verbosity=0, stream=sys.stdout).run(
        unittest.defaultTestLoader.loadTestsFromTestCase(case))
    took = time.monotonic() - started
    print(f"{args.examples} examples of up to {args.steps} steps, seed {args.seed}: "
          f"{took:.0f} s")
    for what, count in sorted(rt_machine.SEEN.items()):
        print(f"  {what:32s} {count}")
    return 0 if result.wasSuccessful() else 1


if __name__ == "__main__":
    sys.exit(main())
