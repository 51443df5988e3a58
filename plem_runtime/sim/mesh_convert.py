"""Meshes MuJoCo can read: STL and OBJ as they are; any other format trimesh reads (a DAE
visual, a PLY) converted once to OBJ and cached in the launch folder, keyed by the source's
content (SHA-256 of its bytes and its format), as the planner's capsule fit is.

A cached conversion is used from this launch folder or, when this user wrote it in a private
folder (trusted_files.read_private), from a previous launch's: a relaunch of the same package
converts nothing. The source is read with the collision meshes' rules
(description.mesh_files.read_mesh: a regular file, at most 64 MiB), and a native one is held
to them before MuJoCo reads it: a FIFO or a device named by a URDF is refused before a byte
is read.
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
from pathlib import Path

from plem_runtime.atomicio import write_atomic
from plem_runtime.errors import InvalidInput
from plem_runtime.description.mesh_files import MESH_MAX_BYTES, mesh_problem, read_mesh
from plem_runtime.trusted_files import UntrustedFile, read_private, untrusted_folder

log = logging.getLogger("plem.sim")

#: The formats MuJoCo reads itself (its suffix, lower case, as MuJoCo matches it).
NATIVE = (".stl", ".obj")
#: The folder, in a launch folder, of the converted meshes.
CACHE_FOLDER = "sim_meshes"
#: How many previous launch folders are looked in for a conversion.
MAX_PREVIOUS = 8


class MeshConversionError(InvalidInput):
    """A mesh trimesh cannot read or write as OBJ (its text says why)."""


def _convert(data: bytes, suffix: str) -> str:
    import trimesh  # off the fast path: only a package with DAE (or other) meshes needs it

    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=suffix.lstrip("."), force="mesh",
                              process=False)
        text = loaded.export(file_type="obj", include_normals=True, include_texture=False)
    except Exception as exc:  # trimesh and pycollada raise many kinds for a bad file
        raise MeshConversionError(f"{type(exc).__name__}: {exc}") from None
    if not isinstance(text, str) or "\nf " not in "\n" + text:
        raise MeshConversionError("it has no faces")
    return text


def _previous(cache_dir: Path, name: str) -> Path | None:
    """A conversion ``name`` this user made in a previous launch folder (newest first)."""
    folder = cache_dir.parent
    try:
        siblings = sorted((p for p in folder.parent.iterdir() if p != folder),
                          key=lambda p: p.name, reverse=True)[:MAX_PREVIOUS]
    except OSError:
        return None
    for other in siblings:
        candidate = other / CACHE_FOLDER / name
        try:
            read_private(candidate, MESH_MAX_BYTES * 4)
        except (OSError, UntrustedFile):
            continue
        return candidate
    return None


def native_mesh(source: Path, cache_dir: Path | None) -> tuple[Path, str]:
    """A file MuJoCo reads for the mesh at ``source``, and how it was had: "native",
    "cache", "previous launch" or "converted". ``cache_dir``: the launch folder's
    :data:`CACHE_FOLDER` (None: convert into nothing that stays, for ``--print`` and
    validation, whose caller gives a temporary folder). Raises OSError (the file cannot be
    read, or is refused) or MeshConversionError."""
    suffix = source.suffix
    if suffix in NATIVE:
        # MuJoCo reads it: the same rules, by stat alone (a FIFO hung the build, a link to
        # /dev/zero read until memory ran out)
        status, why, _ = mesh_problem(source)
        if status != "ok":
            raise UntrustedFile(why)
        return source, "native"
    data = read_mesh(source)
    digest = hashlib.sha256(suffix.lower().encode() + b"\0" + data).hexdigest()[:32]
    name = f"{digest}.obj"
    assert cache_dir is not None
    target = cache_dir / name
    try:
        read_private(target, MESH_MAX_BYTES * 4)
        return target, "cache"
    except (OSError, UntrustedFile):
        pass
    text = None
    previous = _previous(cache_dir, name)
    if previous is not None:
        text = read_private(previous, MESH_MAX_BYTES * 4).decode("utf-8", "replace")
        how = "previous launch"
    else:
        text = _convert(data, suffix.lower())
        how = "converted"
    os.makedirs(cache_dir, mode=0o700, exist_ok=True)
    problem = untrusted_folder(cache_dir)
    if problem:
        raise UntrustedFile(f"{cache_dir}: {problem}")
    write_atomic(target, text, 0o600)
    return target, how
