"""Collision mesh files: what the validator and the planner accept as a mesh.

A collision mesh (``<collision><geometry><mesh filename=...>``) is found through the package
path (:func:`~plem_runtime.description.package_path.resolve_mesh`). It must be a regular file
(links followed, as in a ROS package) of at most :data:`MESH_MAX_BYTES`: a device such as
``/dev/zero``, a FIFO or a socket is refused before a byte is read, and so is a larger file.
``plem validate-description`` reports such a mesh as PLEM220 (an error: ``plem-launch``
stops), and a mesh that is not found as PLEM221 (a warning: as in MoveIt, the planner starts
and does not check that link, and says so). The planner reads a mesh with the same rules
(:func:`read_mesh`): a mesh that changed into one of these after the launch was validated is
named in the planner's "no collision geometry" warning, never read.
"""

from __future__ import annotations

import os
from pathlib import Path

from plem_runtime.trusted_files import file_problem, read_regular

#: bytes: the largest collision mesh read (the bridge serves visual meshes up to the same
#: size; the corpus' largest mesh is a few MB, and a collision mesh of more is better
#: decimated: the planner fits one capsule to it)
MESH_MAX_BYTES = 64 * 1024 * 1024


def mesh_problem(path: Path) -> tuple[str, str] | None:
    """("missing" or "unusable", why) for the mesh file at ``path``, or None when the
    planner may read it. Only ``stat``: nothing is opened, so a FIFO cannot hang it."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return "missing", f"{path} does not exist"
    except OSError as exc:
        return "unusable", f"{path} cannot be read ({exc.strerror or exc})"
    problem = file_problem(st, MESH_MAX_BYTES)
    return ("unusable", f"{path}: {problem}") if problem else None


def read_mesh(path: Path) -> bytes:
    """The bytes of the mesh at ``path``. Raises OSError (UntrustedFile when it is not a
    regular file or is larger than :data:`MESH_MAX_BYTES`)."""
    return read_regular(path, MESH_MAX_BYTES)
