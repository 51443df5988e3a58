"""Collision mesh files: what the validator and the planner accept as a mesh.

A collision mesh (``<collision><geometry><mesh filename=...>``) is found through the package
path (:func:`~plem_runtime.description.package_path.resolve_mesh`). It must be a regular file
(links followed, as in a ROS package) of at most :data:`MESH_MAX_BYTES`, and all of a
robot's at most :data:`MESHES_MAX_BYTES`: a device such as ``/dev/zero``, a FIFO or a socket
is refused before a byte is read, and so is a larger file. ``plem validate-description``
reports such a mesh as PLEM220 (an error: ``plem-launch`` stops). A mesh that is not found
is no finding (vendor packages are often checked without their meshes installed): as in
MoveIt, the planner starts, does not check that link, and says so. The planner reads a mesh
with the same rules (:func:`read_mesh`): a mesh that changed into one of these after the
launch was validated is named in the planner's "no collision geometry" warning, never read.
"""

from __future__ import annotations

import os
from pathlib import Path

from plem_runtime.trusted_files import file_problem, read_regular

#: bytes: the largest collision mesh read (the bridge serves visual meshes up to the same
#: size; the corpus' largest mesh is a few MB, and a collision mesh of more is better
#: decimated: the planner fits one capsule to it)
MESH_MAX_BYTES = 64 * 1024 * 1024
#: bytes: what the collision meshes of one robot may add up to (the planner holds them while
#: it fits them)
MESHES_MAX_BYTES = 256 * 1024 * 1024


def mesh_problem(path: Path) -> tuple[str, str, int]:
    """("ok", "", its size), ("missing", why, 0) or ("unusable", why, 0) for the mesh file
    at ``path``. Only ``stat``: nothing is opened, so a FIFO cannot hang it."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return "missing", f"{path} does not exist", 0
    except OSError as exc:
        return "unusable", f"{path} cannot be read ({exc.strerror or exc})", 0
    problem = file_problem(st, MESH_MAX_BYTES)
    return ("unusable", f"{path}: {problem}", 0) if problem else ("ok", "", st.st_size)


def read_mesh(path: Path) -> bytes:
    """The bytes of the mesh at ``path``. Raises OSError (UntrustedFile when it is not a
    regular file or is larger than :data:`MESH_MAX_BYTES`)."""
    return read_regular(path, MESH_MAX_BYTES)
