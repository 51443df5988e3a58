"""Headless Chromium for the browser tests (Debian's chromium; .ci/run installs it), driven
over the DevTools protocol with the websockets library. WebGL runs on SwiftShader, Chromium's
software renderer, so the 3D view draws without a GPU."""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import urllib.request
from contextlib import contextmanager
from pathlib import Path

from conftest import free_port, wait_for

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARTIFACTS = Path(__file__).parent / "artifacts"


class Page:
    """One browser tab. Console errors, uncaught exceptions and failed loads are kept in
    ``errors``."""

    def __init__(self, debug_port: int) -> None:
        import websockets.sync.client as wsc

        targets = wait_for(lambda: [t for t in self._targets(debug_port)
                                    if t.get("type") == "page"], timeout=20,
                           what="the Chromium page target")
        self.ws = wsc.connect(targets[0]["webSocketDebuggerUrl"], max_size=None).__enter__()
        self.n = 0
        self.errors: list[str] = []

    @staticmethod
    def _targets(port):
        try:
            return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json").read())
        except OSError:
            return []

    def _event(self, msg: dict) -> None:
        method, params = msg.get("method"), msg.get("params", {})
        if method == "Runtime.consoleAPICalled" and params.get("type") == "error":
            self.errors.append("console: " + " ".join(
                str(a.get("value", a.get("description", ""))) for a in params.get("args", [])))
        elif method == "Runtime.exceptionThrown":
            d = params.get("exceptionDetails", {})
            self.errors.append("exception: " + str(d.get("exception", {}).get(
                "description", d.get("text"))))
        elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
            e = params["entry"]
            self.errors.append(f"log: {e.get('text')} {e.get('url', '')}")

    def call(self, method: str, **params):
        self.n += 1
        self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(30))
            if msg.get("id") == self.n:
                return msg.get("result", {})
            self._event(msg)

    def js(self, expression: str):
        res = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return res.get("result", {}).get("value")

    def screenshot(self, selector: str | None = None) -> bytes:
        """A PNG of the page, or of one element's box."""
        clip = None
        if selector:
            r = self.js(f"(() => {{ const r = document.querySelector({json.dumps(selector)})"
                        ".getBoundingClientRect(); return [r.x, r.y + window.scrollY, "
                        "r.width, r.height]; })()")
            clip = {"x": r[0], "y": r[1], "width": r[2], "height": r[3], "scale": 1}
        args = {"format": "png", **({"clip": clip, "captureBeyondViewport": True}
                                     if clip else {})}
        return base64.b64decode(self.call("Page.captureScreenshot", **args)["data"])


@contextmanager
def chromium(url: str, profile: Path, size: str = "900,800"):
    """A headless Chromium on ``url``; yields its Page with console capture on."""
    debug_port = free_port()
    browser = subprocess.Popen(
        [CHROMIUM, "--headless", "--no-sandbox", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={profile}", f"--remote-debugging-port={debug_port}",
         f"--window-size={size}", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        page = Page(debug_port)
        page.call("Runtime.enable")
        page.call("Log.enable")
        page.call("Page.enable")
        page.call("Page.navigate", url=url)
        yield page
    finally:
        browser.terminate()
        try:
            browser.wait(10)
        except subprocess.TimeoutExpired:
            browser.kill()
            browser.wait(10)
