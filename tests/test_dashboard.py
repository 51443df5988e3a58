"""The dashboard in headless Chromium (Debian's chromium; .ci/run installs it): the page loads
from the bridge, speaks the bridge's protocol, and its joint bars move while a goal runs. A
screenshot is saved as tests/artifacts/dashboard.png."""

import time

import pytest

from plem_runtime.client import RobotClient
from browser import ARTIFACTS, CHROMIUM, chromium
from conftest import Launch, free_port, wait_for


BAR = 'parseFloat(document.querySelector(\'[data-joint="joint0"] .bar\')?.style.width || "-1")'


def connected(page) -> None:
    """The page shows joint bars and says it is connected."""
    wait_for(lambda: (page.js(BAR) or -1) > 0, timeout=20, what="the joint bars")
    wait_for(lambda: page.js("document.getElementById('conn').textContent") == "connected",
             what="the page connected")


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt install chromium)")
def test_dashboard_bars_move_while_a_goal_executes(tmp_path):
    bridge_port = free_port()
    with Launch(tmp_path, f"bridge_port:={bridge_port}", "ai_server:=false",
                "planner:=false") as launch:
        launch.ready()
        with chromium(f"http://127.0.0.1:{bridge_port}/", tmp_path / "profile") as page:
            connected(page)
            wait_for(lambda: (page.js("document.querySelectorAll('[data-component]').length")
                              or 0) == 7, what="the component table")  # camera: off
            assert "running" in page.js(
                "document.querySelector('[data-component=\"rt_driver\"]').textContent")
            before = page.js(BAR)
            with RobotClient("wim", connect=[launch.endpoint]) as client:
                asked = time.time()
                client.set_mode("TRAJECTORY")
                wait_for(lambda: client.robot_state(newer_than=asked).accepting_commands,
                         what="accepting commands")
                goal = client.move_to({"joint0": 1.2}, velocity_scaling=0.3)
                assert goal.accepted
                seen = set()
                wait_for(lambda: seen.add(round(page.js(BAR), 1)) or len(seen) >= 4,
                         timeout=20, what="the bar moving through several widths")
                assert goal.result(timeout=20).status.value == "succeeded"
            wait_for(lambda: page.js(BAR) > before + 10, what="the bar at the new position")
            assert "TRAJECTORY" in page.js("document.getElementById('mode').textContent")
            png = page.screenshot()
            ARTIFACTS.mkdir(exist_ok=True)
            (ARTIFACTS / "dashboard.png").write_bytes(png)
            assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt install chromium)")
def test_the_dashboard_works_when_opened_with_its_token(tmp_path):
    """With tokens set, the dashboard, /web/ and the meshes need one too (issue 27): opened
    as http://host:port/?token=<token>, the page, its scripts (through a cookie the bridge
    sets) and its WebSockets are authenticated, with the token's role."""
    import urllib.error
    import urllib.request

    bridge_port = free_port()
    with Launch(tmp_path, f"bridge_port:={bridge_port}", "ai_server:=false", "planner:=false",
                "robot_name:=dashsec", env={"PLEM_BRIDGE_TOKEN": "op-token",
                                             "PLEM_BRIDGE_READONLY_TOKEN": "ro-token"}) as launch:
        launch.ready()
        base = f"http://127.0.0.1:{bridge_port}"
        for path in ("/", "/web/view.js"):
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(base + path, timeout=10)
            assert err.value.code == 401 and b"?token=" in err.value.read()
        with chromium(f"{base}/?token=ro-token", tmp_path / "profile") as page:
            connected(page)
            wait_for(lambda: page.js("window.plemView && plemView.loaded") is True, timeout=40,
                     what=lambda: f"the 3D view loaded (errors {page.errors})")
            wait_for(lambda: page.js("plemView.jointUpdates") > 0, what="the view's joints")
            assert "BRAKED" in page.js("document.getElementById('mode').textContent")
            assert page.js("location.search") == ""  # the token left the address bar
            assert page.errors == [], page.errors
