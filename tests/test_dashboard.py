"""The dashboard in headless Chromium (Debian's chromium; .ci/run installs it): the page loads
from the bridge, speaks the bridge's protocol, and its joint bars move while a goal runs. A
screenshot is saved as tests/artifacts/dashboard.png."""

import base64
import json
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest

from plem_runtime.client import RobotClient
from conftest import Launch, free_port, wait_for

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARTIFACTS = Path(__file__).parent / "artifacts"


class Page:
    """One browser tab driven over the DevTools protocol (with the websockets library)."""

    def __init__(self, debug_port: int) -> None:
        import websockets.sync.client as wsc

        targets = wait_for(lambda: [t for t in self._targets(debug_port)
                                    if t.get("type") == "page"], timeout=20,
                           what="the Chromium page target")
        self.ws = wsc.connect(targets[0]["webSocketDebuggerUrl"], max_size=None).__enter__()
        self.n = 0

    @staticmethod
    def _targets(port):
        try:
            return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json").read())
        except OSError:
            return []

    def call(self, method: str, **params):
        self.n += 1
        self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(20))
            if msg.get("id") == self.n:
                return msg.get("result", {})

    def js(self, expression: str):
        res = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return res.get("result", {}).get("value")


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt install chromium)")
def test_dashboard_bars_move_while_a_goal_executes(tmp_path):
    bridge_port, debug_port = free_port(), free_port()
    with Launch(tmp_path, f"bridge_port:={bridge_port}", "ai_server:=false",
                "planner:=false") as launch:
        launch.ready()
        browser = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
             "--no-first-run", "--disable-background-networking", "--disable-component-update",
             "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}",
             f"--remote-debugging-port={debug_port}", "--window-size=900,800",
             f"http://127.0.0.1:{bridge_port}/"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            page = Page(debug_port)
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
            shot = page.call("Page.captureScreenshot", format="png")["data"]
            ARTIFACTS.mkdir(exist_ok=True)
            png = base64.b64decode(shot)
            (ARTIFACTS / "dashboard.png").write_bytes(png)
            assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
        finally:
            browser.terminate()
            try:
                browser.wait(10)
            except subprocess.TimeoutExpired:
                browser.kill()
