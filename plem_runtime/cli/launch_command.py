"""``plem-launch``: bring a robot up from its description package.

    plem-launch                                          # the default robot, simulated
    plem-launch description_package:=my_robot_description
    plem-launch robot_type:=indyrp2_v2 bridge:=false ai_server:=false
    plem-launch my_robot_description bringup.launch.py   # a package's launch file
    plem-launch policy_host zenoh_connect:=tcp/robot-pc:7447   # a profile of bringup/
    plem-launch --print description_package:=my_robot_description

With no launch file it runs the integrated launcher, ``bringup/plem_launch.py``. It
resolves and checks the package, generates what it lacks into a new launch folder
(/tmp/wim_launch_<timestamp>/), hosts this host's Zenoh router, starts and supervises the
components, and on SIGINT or SIGTERM stops the arm first (the RT driver's category-1 stop),
then every other component at once. Exit code 0: a
requested shutdown in which every component stopped cleanly; 1: a launch error or a
component that failed or had to be killed; 2: bad usage.
"""

from __future__ import annotations

import os
import sys
import time

#: plem-launch's own start-up, in time.monotonic() from this module's import (logged with
#: PLEM_STARTUP_TIMES=1, as the components' phases: plem_runtime.bus.session.STARTUP).
PHASES: dict[str, float] = {"start": time.monotonic()}
# run as ``python -m``: this module is __main__, and its PHASES the ones launch_run reads
sys.modules.setdefault("plem_runtime.cli.launch_command", sys.modules[__name__])


def trace_memory() -> None:
    """A diagnostic: with PLEM_TRACEMALLOC=<path> in the environment, trace the Python heap
    from here on (10 frames), and on each SIGUSR2 write a snapshot to ``<path>.<n>``
    (n = 1, 2, ...; ``tracemalloc.Snapshot.load`` reads it). Off by default: tracing costs
    memory and time. tests/soak/restart_growth.py compares snapshots across restarts."""
    path = os.environ.get("PLEM_TRACEMALLOC")
    if not path:
        return
    import signal
    import tracemalloc

    tracemalloc.start(10)
    taken = [0]

    def dump(signum, frame) -> None:
        taken[0] += 1
        tracemalloc.take_snapshot().dump(f"{path}.{taken[0]}")

    signal.signal(signal.SIGUSR2, dump)


def main(argv: list[str] | None = None) -> int:
    """Start the fork server first (plem_runtime.launch.fork_server: its imports then run
    beside this process's own imports, checks and generation), then launch."""
    argv = sys.argv[1:] if argv is None else argv
    trace_memory()
    from plem_runtime.launch.fork_server import ForkServers, starts_components

    forks = None
    if starts_components(argv):
        try:
            forks = ForkServers()
        except OSError:  # no process or socket to spare: every component starts fresh
            forks = None
    PHASES["forks"] = time.monotonic()
    try:
        from plem_runtime.cli import launch_run

        return launch_run.main(argv, forks)
    except KeyboardInterrupt:  # a Ctrl-C before launch_run's own handling
        return 130
    finally:
        if forks is not None:
            forks.close()


if __name__ == "__main__":
    sys.exit(main())
