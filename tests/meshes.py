"""Small collision-mesh fixtures written by the tests: binary STL files of cylinders, and a
package whose collision geometry is meshes (package:// URIs), as most vendor URDFs give it."""

from __future__ import annotations

import math
import re
import struct
from pathlib import Path


def cylinder_triangles(radius: float, length: float, sides: int = 24):
    """Triangles of a closed cylinder along z, centred on the origin."""
    h = length / 2
    ring = [(radius * math.cos(2 * math.pi * k / sides), radius * math.sin(2 * math.pi * k / sides))
            for k in range(sides)]
    tris = []
    for k in range(sides):
        (x0, y0), (x1, y1) = ring[k], ring[(k + 1) % sides]
        tris += [((x0, y0, -h), (x1, y1, -h), (x1, y1, h)), ((x0, y0, -h), (x1, y1, h), (x0, y0, h)),
                 ((0, 0, h), (x0, y0, h), (x1, y1, h)), ((0, 0, -h), (x1, y1, -h), (x0, y0, -h))]
    return tris


def write_stl(path: Path, triangles, scale: float = 1.0) -> Path:
    """A binary STL (as vendors ship them), vertices divided by ``scale``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    out = [b"plem test mesh".ljust(80, b" "), struct.pack("<I", len(triangles))]
    for tri in triangles:
        out.append(struct.pack("<3f", 0.0, 0.0, 0.0))
        for v in tri:
            out.append(struct.pack("<3f", *(c / scale for c in v)))
        out.append(b"\0\0")
    path.write_bytes(b"".join(out))
    return path


def mesh_collisions(pkg: Path, scale: float = 0.001) -> list[str]:
    """Replace every <cylinder> collision of a rendered package's URDF with the same
    cylinder as a binary STL under meshes/collision/ (in millimetres, with scale=0.001, as
    vendor meshes often are). Returns the links changed."""
    urdf = next((pkg / "urdf").glob("*.urdf.xacro"))
    text = urdf.read_text()
    changed = []

    def repl(match):
        link = match.group(1)
        body = match.group(2)
        cyl = re.search(r'<collision>(.*?)<geometry><cylinder radius="([\d.]+)" '
                        r'length="([\d.]+)"/></geometry>', body, re.DOTALL)
        if not cyl:
            return match.group(0)
        radius, length = float(cyl.group(2)), float(cyl.group(3))
        name = link.replace("${prefix}", "")
        write_stl(pkg / "meshes" / "collision" / f"{name}.stl",
                  cylinder_triangles(radius, length), scale)
        changed.append(name)
        mesh = (f'<geometry><mesh filename="package://{pkg.name}/meshes/collision/{name}.stl" '
                f'scale="{scale} {scale} {scale}"/></geometry>')
        new_body = body.replace(cyl.group(0), f"<collision>{cyl.group(1)}{mesh}", 1)
        return match.group(0).replace(body, new_body)

    text = re.sub(r'<link name="([^"]+)">(.*?)</link>', repl, text, flags=re.DOTALL)
    urdf.write_text(text)
    return changed
