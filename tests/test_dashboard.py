"""The dashboard in headless Chromium (Debian's chromium; .ci/run installs it): the page loads
from the bridge, speaks the bridge's protocol, and its joint bars move while a goal runs. A
screenshot is saved as tests/artifacts/dashboard.png."""

import time

import pytest

from plem_runtime.client import RobotClient
from browser import ARTIFACTS, CHROMIUM, chromium
from conftest import Launch, free_port, wait_for


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt install chromium)")
def test_dashboard_bars_move_while_a_goal_executes(tmp_path):
    bridge_port = free_port()
    with Launch(tmp_path, f"bridge_port:={bridge_port}", "ai_server:=false",
                "planner:=false") as launch:
        launch.ready()
        with chromium(f"http://127.0.0.1:{bridge_port}/", tmp_path / "profile") as page:
            bar = 'parseFloat(document.querySelector(\'[data-joint="joint0"] .bar\')' \
                  '?.style.width || "-1")'
            wait_for(lambda: (page.js(bar) or -1) > 0, timeout=20, what="the joint bars")
            wait_for(lambda: page.js("document.getElementById('conn').textContent")
                     == "connected", what="the page connected")
            wait_for(lambda: (page.js("document.querySelectorAll('[data-component]').length")
                              or 0) == 6, what="the component table")
            assert "running" in page.js(
                "document.querySelector('[data-component=\"rt_driver\"]').textContent")
            before = page.js(bar)
            with RobotClient("wim", connect=[launch.endpoint]) as client:
                asked = time.time()
                client.set_mode("TRAJECTORY")
                wait_for(lambda: client.robot_state(newer_than=asked).accepting_commands,
                         what="accepting commands")
                goal = client.move_to({"joint0": 1.2}, velocity_scaling=0.3)
                assert goal.accepted
                seen = set()
                wait_for(lambda: seen.add(round(page.js(bar), 1)) or len(seen) >= 4,
                         timeout=20, what="the bar moving through several widths")
                assert goal.result(timeout=20).status.value == "succeeded"
            wait_for(lambda: page.js(bar) > before + 10, what="the bar at the new position")
            assert "TRAJECTORY" in page.js("document.getElementById('mode').textContent")
            png = page.screenshot()
            ARTIFACTS.mkdir(exist_ok=True)
            (ARTIFACTS / "dashboard.png").write_bytes(png)
            assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
