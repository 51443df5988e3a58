"""The dashboard's 3D view in headless Chromium (WebGL on SwiftShader): the page loads with no
console errors, the robot is drawn (built-in cylinders, and a package of STL meshes through
package:// and file:// URIs), it moves with joint_states, and the ghosts show the commanded
pose and the planner's goal. The view's screenshot is saved as tests/artifacts/view.png."""

import io
import struct

import pytest

from plem_runtime.client import RobotClient
from browser import ARTIFACTS, CHROMIUM, chromium
from conftest import Launch, brake, free_port, trajectory_mode, wait_for

#: per test, never the module (a skip is a hidden failure): both tests need the browser
needs_chromium = pytest.mark.skipif(CHROMIUM is None,
                                    reason="chromium is not installed (apt install chromium)")


def image(png: bytes):
    from PIL import Image

    return Image.open(io.BytesIO(png)).convert("RGB")


def changed(a, b, threshold: int = 40):
    """The box around the pixels that differ between two images, and how many there are."""
    from PIL import ImageChops

    diff = ImageChops.difference(a, b).convert("L").point(lambda v: 255 if v > threshold else 0)
    return diff.getbbox(), diff.histogram()[255]


def drawn(page, share: float = 0.01):
    """The view with and without the arm: (the view, (the arm's box, its pixel count)), once
    the arm covers more than ``share`` of the canvas (not a blank canvas). On a loaded
    machine a screenshot can still show the frame before the last one: it is taken again
    until the two differ."""
    def shot(visible: bool):
        frames = page.js("plemView.frames")
        page.js(f"plemView.models.actual.visible = {str(visible).lower()}; plemView.redraw()")
        wait_for(lambda: page.js("plemView.frames") > frames, what="a new frame")
        return image(page.screenshot("#view"))
    seen = []

    def measured():
        without, with_arm = shot(False), shot(True)
        seen[:] = [with_arm, changed(without, with_arm)]
        box, pixels = seen[1]
        return box is not None and pixels > share * with_arm.size[0] * with_arm.size[1]
    wait_for(measured, timeout=30, interval=0.2,
             what=lambda: f"the arm drawn over {share:.0%} of the view (last: {seen[1:]})")
    return seen[0], seen[1]


def ready(page, meshes: int = 0):
    wait_for(lambda: page.js("window.plemView && plemView.loaded") is True, timeout=40,
             what=lambda: f"the 3D view loaded ({page.js('JSON.stringify(window.plemView)')}, "
                          f"errors {page.errors})")
    wait_for(lambda: page.js("plemView.jointUpdates") > 0, what="joint states in the view")
    assert page.js("plemView.error") is None
    assert page.js("plemView.meshes") == meshes and page.js("plemView.meshErrors") == 0


@needs_chromium
def test_the_view_draws_the_arm_moves_with_it_and_shows_the_ghosts(tmp_path):
    port = free_port()
    with Launch(tmp_path, "robot_name:=viewbot", f"bridge_port:={port}",
                "ai_server:=false") as launch:
        launch.ready(60)
        launch.wait_line("planner ready", 60)
        with chromium(f"http://127.0.0.1:{port}/", tmp_path / "profile", "1000,1300") as page:
            ready(page)
            before, (box, pixels) = drawn(page)
            w, h = before.size
            with RobotClient("viewbot", connect=[launch.endpoint]) as client:
                trajectory_mode(client)
                # a slow move: the commanded ghost shows while it runs
                goal = client.move_to({"joint0": 1.0, "joint1": -0.6}, velocity_scaling=0.3)
                assert goal.accepted
                wait_for(lambda: page.js("plemView.ghost") is True, timeout=20,
                         what="the commanded ghost while the goal runs")
                assert goal.result(timeout=30).error_code == 0
                wait_for(lambda: page.js("plemView.ghost") is False, what="the ghost gone")
                updates = page.js("plemView.jointUpdates")
                wait_for(lambda: page.js("plemView.jointUpdates") > updates + 3,
                         what="joint states after the move")
                after, (box2, _) = drawn(page)
                moved_box, moved = changed(before, after)
                assert moved_box is not None and moved > 0.005 * w * h
                # the change is where the arm is, before or after the move
                lo_x, lo_y = min(box[0], box2[0]), min(box[1], box2[1])
                hi_x, hi_y = max(box[2], box2[2]), max(box[3], box2[3])
                assert lo_x <= moved_box[0] and lo_y <= moved_box[1]
                assert moved_box[2] <= hi_x and moved_box[3] <= hi_y
                # the planner's goal: an orange ghost where the plan ends
                reply = client.plan(named_state="home")
                assert reply.ok, reply.reason
                wait_for(lambda: page.js("plemView.goal") is True, what="the goal ghost")
                brake(client, "the arm braked")
            ARTIFACTS.mkdir(exist_ok=True)
            (ARTIFACTS / "view.png").write_bytes(page.screenshot("#view"))
            assert page.errors == [], page.errors


def box_stl() -> bytes:
    """A unit cube centred on the origin, as a binary STL."""
    corners = [(x, y, z) for x in (-.5, .5) for y in (-.5, .5) for z in (-.5, .5)]
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
             (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    out = bytearray(b"plem test cube".ljust(80, b" ") + struct.pack("<I", len(faces)))
    for f in faces:
        out += struct.pack("<3f", 0, 0, 0)
        for i in f:
            out += struct.pack("<3f", *corners[i])
        out += b"\0\0"
    return bytes(out)


@needs_chromium
def test_a_mesh_robot_is_drawn_from_package_and_file_uris(tmp_path, make_pkg):
    import re

    pkg = make_pkg("meshbot")
    (pkg / "meshes").mkdir()
    (pkg / "meshes" / "box.stl").write_bytes(box_stl())
    xacro = pkg / "urdf" / "meshbot.urdf.xacro"
    n = {"k": 0}

    def to_mesh(match):
        r, length = float(match.group(2)), float(match.group(3))
        n["k"] += 1
        uri = (f"file://{pkg / 'meshes' / 'box.stl'}" if n["k"] == 1 else
               "package://meshbot_description/meshes/box.stl")
        return (f'{match.group(1)}<geometry><mesh filename="{uri}" '
                f'scale="{2 * r} {2 * r} {length}"/></geometry>')
    visuals = re.sub(r'(<visual>\s*<origin[^>]*/>\s*)<geometry><cylinder radius="([\d.]+)" '
                     r'length="([\d.]+)"/></geometry>', to_mesh, xacro.read_text())
    assert n["k"] >= 6, "the fixture's visuals were not all turned into meshes"
    xacro.write_text(visuals)
    port = free_port()
    with Launch(tmp_path, f"description_package:={pkg}", "robot_name:=meshview",
                f"bridge_port:={port}", "ai_server:=false", "planner:=false") as launch:
        launch.ready(60)
        with chromium(f"http://127.0.0.1:{port}/", tmp_path / "profile", "1000,1300") as page:
            ready(page, meshes=3 * n["k"])  # the arm and its two ghosts
            drawn(page)
            assert page.errors == [], page.errors
        # only what the description names is served: no other file, no way out of web/
        import urllib.error
        import urllib.request

        base = f"http://127.0.0.1:{port}"
        mesh = f"{base}/mesh/package/meshbot_description/meshes/box.stl"
        assert urllib.request.urlopen(mesh, timeout=10).read() == box_stl()
        for path in ("/mesh/file/etc/passwd", "/mesh/package/meshbot_description/package.xml",
                     "/web/..%2F..%2Fbridge/server.py", "/web/../web_files.py"):
            try:
                urllib.request.urlopen(base + path, timeout=10)
                raise AssertionError(f"{path} was served")
            except urllib.error.HTTPError as exc:
                assert exc.code == 404, path
        assert "mesh(es) not found" not in launch.text
