"""The files the dashboard's 3D view loads over HTTP from the bridge's port: the vendored
scripts under ``web/`` (three.js and urdf-loader in ``web/vendor/``, with their licences and
versions: no CDN, robots are often offline), and the robot's meshes.

Meshes are served only when the robot description names them: each ``<mesh filename=...>`` of
the expanded URDF is resolved once, through the package path for ``package://`` URIs (as the
planner resolves them), or as an absolute ``file://`` path. The page asks for
``/mesh/package/<pkg>/<path>`` or ``/mesh/file/<absolute path>``; anything else is a 404. A
COLLADA mesh may name textures beside it: image files in a served mesh's folder are served
too.

Files are read by :meth:`WebFiles.read`, which the bridge calls off its event loop (a slow
disk held every client once): at most :data:`MAX_FILE_BYTES` each, and kept once read (up
to :data:`CACHE_BYTES` in all), so that many clients of one robot share one copy.
"""

from __future__ import annotations

import mimetypes
import xml.etree.ElementTree as ET
from pathlib import Path

from plem_runtime.description.package_path import PackagePath, resolve_mesh
from plem_runtime.errors import FileNotRead

#: bytes: the largest file served (the corpus' largest visual mesh is a few MB; a mesh of
#: more is better decimated than sent to every browser)
MAX_FILE_BYTES = 64 * 1024 * 1024
#: bytes: what the files kept in memory may add up to
CACHE_BYTES = 256 * 1024 * 1024
WEB = Path(__file__).with_name("web")
TEXTURES = {".png", ".jpg", ".jpeg", ".tga", ".bmp"}
TYPES = {".js": "text/javascript", ".html": "text/html; charset=utf-8",
         ".stl": "model/stl", ".dae": "model/vnd.collada+xml", ".obj": "model/obj"}


def mesh_url(uri: str) -> str | None:
    """The path the page asks for a mesh URI (what its URL modifier makes of it)."""
    if uri.startswith("package://"):
        return "/mesh/package/" + uri[len("package://"):]
    if uri.startswith("file://"):
        return "/mesh/file" + uri[len("file://"):]
    return None


def content_type(path: Path) -> str:
    suffix = path.suffix.lower()
    return TYPES.get(suffix) or mimetypes.guess_type(path.name)[0] or "application/octet-stream"


class FileTooLarge(FileNotRead, OSError):
    """A file above :data:`MAX_FILE_BYTES`: not served."""


class WebFiles:
    """What the bridge serves besides the dashboard page: ``lookup(path)`` gives the file for
    a request path, or None; ``read(path)`` the file and its bytes."""

    def __init__(self, urdf_xml: str, package_path: PackagePath | None = None,
                 own: dict[str, Path] | None = None) -> None:
        """``own``: packages known by their folder (the launched package, which may have been
        given as a path and need not be on the package path)."""
        self.meshes: dict[str, Path] = {}
        self.missing: list[str] = []
        package_path = package_path or PackagePath()
        try:
            root = ET.fromstring(urdf_xml)
        except ET.ParseError:
            root = None
        for mesh in (root.iter("mesh") if root is not None else ()):
            uri = mesh.get("filename", "")
            url = mesh_url(uri)
            pkg = uri[len("package://"):].partition("/")[0] if uri.startswith("package://") \
                else None
            if pkg in (own or {}):
                path = own[pkg] / uri[len("package://") + len(pkg) + 1:]
            else:
                path = resolve_mesh(uri, package_path) if url else None
            if url and path is not None and path.is_file():
                self.meshes[url] = path.resolve()
            elif uri:
                self.missing.append(uri)
        self._texture_dirs = {p.parent for p in self.meshes.values()}
        self._cache: dict[Path, bytes] = {}
        self._cached_bytes = 0

    def read(self, request_path: str) -> tuple[Path, bytes] | None:
        """The file for a request path and its bytes, or None; FileTooLarge above
        :data:`MAX_FILE_BYTES`. Blocking: call it off the event loop."""
        path = self.lookup(request_path)
        if path is None:
            return None
        data = self._cache.get(path)
        if data is not None:
            return path, data
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise FileTooLarge(f"{path.name} is {size / 2 ** 20:.1f} MiB, more than the "
                               f"{MAX_FILE_BYTES // 2 ** 20} MiB the bridge serves")
        data = path.read_bytes()
        if len(data) > MAX_FILE_BYTES:
            raise FileTooLarge(f"{path.name} grew past {MAX_FILE_BYTES // 2 ** 20} MiB")
        if self._cached_bytes + len(data) <= CACHE_BYTES:
            self._cache[path] = data
            self._cached_bytes += len(data)
        return path, data

    def lookup(self, request_path: str) -> Path | None:
        if request_path.startswith("/web/"):
            path = (WEB / request_path[len("/web/"):]).resolve()
            return path if path.is_file() and WEB.resolve() in path.parents else None
        if request_path in self.meshes:
            return self.meshes[request_path]
        if request_path.startswith("/mesh/"):  # a texture beside a served mesh
            for url, mesh in self.meshes.items():
                base = url.rsplit("/", 1)[0] + "/"
                if request_path.startswith(base):
                    rel = request_path[len(base):]
                    path = (mesh.parent / rel).resolve()
                    if path.suffix.lower() in TEXTURES and path.is_file() and \
                            any(d == path.parent or d in path.parents
                                for d in self._texture_dirs):
                        return path
        return None
