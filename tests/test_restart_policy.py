"""The restart policy (plem_runtime.launch.restart_policy): what a restart can fix is
restarted, what it cannot fails at once (issue 28, item 14), and a launch that stops while a
component is down after a failure says so in its exit code (item 11)."""

import os
import signal
from pathlib import Path

import pytest

from conftest import Launch, node_pids, robot_name, wait_for
from plem_runtime.errors import ExitCode
from plem_runtime.launch import restart_policy
from plem_runtime.launch.restart_policy import RestartPolicy
from plem_runtime.rt.shm import SHM_DIR, segment_name


@pytest.mark.parametrize("mode", ["on-failure", "always"])
def test_a_configuration_error_is_never_restarted(mode):
    restart_wanted = restart_policy.restart_wanted
    policy = RestartPolicy(mode=mode)
    assert not restart_wanted(policy, int(ExitCode.CONFIG))
    assert restart_wanted(policy, 1)  # a crash: a restart may clear it
    assert restart_wanted(policy, None)  # a hang, or a start that never got ready
    assert restart_wanted(policy, -signal.SIGKILL)
    assert restart_wanted(policy, 0) == (mode == "always")


def test_never_restarts_nothing():
    assert not restart_policy.restart_wanted(RestartPolicy(mode="never"), 1)


SMALL = ("planner:=false", "bridge:=false", "ai_server:=false", "robot_state_publisher:=false")


def test_a_second_rt_driver_for_the_same_robot_fails_at_once(tmp_path, request):
    """'Robot already has a running RT driver' was retried five times over 15 s; it is a
    configuration error (one robot_name, one robot): failed at once, said once."""
    robot = robot_name(request)
    with Launch(tmp_path, f"robot_name:={robot}", *SMALL) as first:
        first.ready()
        with Launch(tmp_path, f"robot_name:={robot}", *SMALL) as second:
            assert second.proc.wait(60) == ExitCode.CONFIG, second.text
            second._reader.join(5)
            assert second.text.count("already has a running RT driver") == 1, second.text
            assert "HOW:" in second.text and "Traceback" not in second.text
            assert "rt_driver: starting -> failed (exited with code 78" in second.text
            assert "backoff" not in second.text, second.text
            # what starts after it (start:=parallel: at once) is stopped, never restarted
            assert "controller_manager: stopping -> stopped (rt_driver failed" in second.text
        assert first.proc.poll() is None
        assert "rt_driver: running ->" not in first.text  # the first robot undisturbed
        assert first.stop(signal.SIGINT) == 0, first.text


BACKOFF_LONG = '''
from plem_runtime.launch import Bringup

def generate_bringup():
    return Bringup(description_package="wim_description", planner=False, bridge=False,
                   ai_server=False, robot_state_publisher=False,
                   restart={"rt_driver": {"backoff_initial": 120, "backoff_max": 120}})
'''


def test_a_launch_stopped_while_a_component_is_down_after_a_failure_is_no_success(
        tmp_path, request):
    """Ctrl-C while a component waited out its back-off exited 0, as if all were well: a
    launch whose components had failed could never be told from one that ran."""
    launch_file = tmp_path / "long.launch.py"
    launch_file.write_text(BACKOFF_LONG)
    robot = robot_name(request)
    request.addfinalizer(lambda: (SHM_DIR / segment_name(robot)).unlink(missing_ok=True))
    with Launch(tmp_path, str(launch_file), f"robot_name:={robot}") as launch:
        launch.ready()
        pid = next(p for p in node_pids(str(launch.root)) if "rt_driver" in
                   Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace"))
        os.kill(pid, signal.SIGKILL)
        launch.wait_line("rt_driver: running -> backoff (killed by SIGKILL")
        assert launch.stop(signal.SIGINT) == 1, launch.text
        assert "rt_driver is down after a failure" in launch.text
