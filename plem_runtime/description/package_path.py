"""The package path: how a description package is found by name, without ROS.

A package is a folder with a ``package.xml`` whose ``<name>`` is the package name (the folder
may be named differently). Names are looked up in this order, first match wins:

1. the folders of ``PLEM_PACKAGE_PATH`` (colon-separated). Each folder is a package, or holds
   packages one or two levels down (``ws/src/my_robot_description`` is found from ``ws/src``
   or from ``ws``);
2. ``<prefix>/share/<name>`` under each prefix of ``AMENT_PREFIX_PATH`` (a ROS2 install);
3. the folders of ``ROS_PACKAGE_PATH``, scanned like ``PLEM_PACKAGE_PATH``;
4. the built-in packages shipped in ``configs/`` (``configs`` once installed).

A package given as a path (``./my_robot_description``) is used as it is and is found first
under its own name, so its ``$(find my_robot_description)`` includes resolve to it. The same
lookup serves xacro's ``$(find pkg)`` (see :mod:`plem_runtime.description.xacro_expand`).

Example::

    >>> PackagePath().resolve("wim_description").name
    'wim_description'
"""

from __future__ import annotations

import difflib
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Mapping

from plem_runtime.errors import PackageNotFoundError
from plem_runtime.description.bounded_read import FileRefused, read_regular
from plem_runtime.resources import resource_dir

DEFAULT_PACKAGE = "wim_description"

#: A package.xml larger than this is not read (a real one is a few kB).
MAX_PACKAGE_XML_BYTES = 1_000_000

#: How deep below a PLEM_PACKAGE_PATH / ROS_PACKAGE_PATH folder packages are looked for.
SCAN_DEPTH = 2

# Folders that never hold packages worth scanning; skipping them keeps a scan of a workspace
# root fast (build/ and install/ of a colcon workspace hold copies of every package).
_SKIP_DIRS = frozenset({"build", "install", "log", ".git", "__pycache__", "node_modules"})


@dataclass(frozen=True)
class Package:
    """A description package found on the package path."""

    name: str
    path: Path
    #: Where it was found: PLEM_PACKAGE_PATH, AMENT_PREFIX_PATH, ROS_PACKAGE_PATH, built-in or path.
    source: str


def builtin_root() -> Path:
    """The folder holding the built-in description packages."""
    return resource_dir("configs")


def read_package_name(package_xml: Path) -> str | None:
    """The ``<name>`` of a package.xml, or None when it cannot be read or has none."""
    try:
        root = ET.fromstring(read_regular(package_xml, MAX_PACKAGE_XML_BYTES))
    except (OSError, ET.ParseError, ValueError, FileRefused):
        return None
    name = root.findtext("name")
    return name.strip() if name and name.strip() else None


def _is_dir(path: Path) -> bool:
    try:
        return path.is_dir()
    except OSError:  # a symlink loop, a permission problem
        return False


def _children(path: Path) -> list[Path]:
    try:
        return sorted(p for p in path.iterdir() if p.name not in _SKIP_DIRS and _is_dir(p))
    except OSError:
        return []


def _scan(folder: Path, depth: int = SCAN_DEPTH) -> Iterator[Path]:
    """Package folders at ``folder`` or up to ``depth`` levels below it."""
    if not _is_dir(folder):
        return
    if (folder / "package.xml").is_file():
        yield folder
        return
    if depth <= 0:
        return
    for child in _children(folder):
        yield from _scan(child, depth - 1)


def _split(value: str | None) -> list[Path]:
    return [Path(p) for p in (value or "").split(os.pathsep) if p.strip()]


@dataclass
class PackagePath:
    """The ordered search roots of the package path, read from an environment mapping.

    It holds no global state: build one per resolution (it is cheap), or keep one for a whole
    command so the scan is done once.
    """

    environ: Mapping[str, str] = field(default_factory=lambda: dict(os.environ))
    builtins: Path = field(default_factory=builtin_root)
    #: Packages given as paths; they are found first under their own names.
    explicit: list[Package] = field(default_factory=list)
    _index: list[Package] | None = field(default=None, repr=False)

    def roots(self) -> list[tuple[str, Path]]:
        """(source, folder) pairs in lookup order, for messages."""
        roots: list[tuple[str, Path]] = []
        roots += [("PLEM_PACKAGE_PATH", p) for p in _split(self.environ.get("PLEM_PACKAGE_PATH"))]
        roots += [("AMENT_PREFIX_PATH", p / "share")
                  for p in _split(self.environ.get("AMENT_PREFIX_PATH"))]
        roots += [("ROS_PACKAGE_PATH", p) for p in _split(self.environ.get("ROS_PACKAGE_PATH"))]
        roots.append(("built-in", self.builtins))
        return roots

    def packages(self) -> list[Package]:
        """Every package on the path, in lookup order (a name may appear more than once)."""
        if self._index is None:
            index: list[Package] = []
            for source, root in self.roots():
                depth = 1 if source == "AMENT_PREFIX_PATH" else SCAN_DEPTH
                if source == "built-in":
                    folders: Iterator[Path] = iter(_children(root))
                else:
                    folders = _scan(root, depth)
                for folder in folders:
                    name = read_package_name(folder / "package.xml")
                    if name:
                        index.append(Package(name, folder.resolve(), source))
            self._index = index
        return list(self.explicit) + self._index

    def find(self, name: str) -> Package:
        """The first package named ``name``; raises PackageNotFoundError listing the roots."""
        for pkg in self.packages():
            if pkg.name == name:
                return pkg
        raise self._not_found(name)

    def find_path(self, name: str) -> str:
        """``$(find name)`` for xacro: the package folder as a string."""
        return str(self.find(name).path)

    def add(self, package: Package) -> None:
        """Make ``package`` (given by path) the first match for its name."""
        self.explicit.insert(0, package)

    def resolve(self, ref: str) -> Package:
        """A package from a name or a path; a path's package is added to this path."""
        if not ref or not ref.strip():
            raise self._not_found(ref)
        looks_like_path = os.sep in ref or ref in (".", "..") or ref.startswith("~")
        if not looks_like_path:
            try:
                return self.find(ref)
            except PackageNotFoundError:
                if not (Path(ref) / "package.xml").is_file():
                    raise
        pkg = package_at(Path(ref).expanduser())
        self.add(pkg)
        return pkg

    def _not_found(self, name: str) -> PackageNotFoundError:
        roots = self.roots()
        searched = "; ".join(f"{src}: {root}" for src, root in roots)
        names = sorted({p.name for p in self.packages()})
        close = difflib.get_close_matches(name, names, n=3, cutoff=0.6)
        why = f"No package.xml with <name>{name}</name> in: {searched}"
        if close:
            how = (f"Did you mean {' or '.join(repr(c) for c in close)}? "
                   f"Otherwise add the folder holding '{name}' to PLEM_PACKAGE_PATH, "
                   f"or give the package as a path (./{name})")
        else:
            builtin = ", ".join(p.name for p in self.packages() if p.source == "built-in")
            how = (f"Add the folder holding '{name}' to PLEM_PACKAGE_PATH (colon-separated), "
                   f"or give the package as a path. Built-in packages: {builtin}")
        return PackageNotFoundError(
            f"Package '{name}' not found",
            what="A description package found through the package path "
                 "(PLEM_PACKAGE_PATH, AMENT_PREFIX_PATH, ROS_PACKAGE_PATH, built-ins)",
            why=why, how=how, code="PLEM001",
        )


def package_at(path: Path) -> Package:
    """The package whose folder is ``path``; raises PackageNotFoundError when it is not one."""
    if not _is_dir(path):
        raise PackageNotFoundError(
            f"No package folder at '{path}'",
            what="A path to a description package folder (one that holds package.xml)",
            why=f"'{path}' does not exist or is not a folder",
            how="Check the path, or give the package by name and add its parent folder to "
                "PLEM_PACKAGE_PATH",
            code="PLEM002",
        )
    xml = path / "package.xml"
    if not xml.is_file():
        raise PackageNotFoundError(
            f"'{path}' is not a description package",
            what="A package folder holds a package.xml whose <name> is the package name",
            why=f"No package.xml in '{path}'",
            how="Create it with `plem create-description`, or add a package.xml "
                "(format 3) with <name>my_robot_description</name>",
            file=xml, code="PLEM002",
        )
    name = read_package_name(xml)
    if not name:
        raise PackageNotFoundError(
            f"package.xml in '{path}' has no readable <name>",
            what="A well-formed package.xml with a <name> element",
            why="package.xml could not be parsed, or <name> is missing or empty",
            how="Fix package.xml; `plem create-description` shows a valid one",
            file=xml, code="PLEM003",
        )
    return Package(name, path.resolve(), "path")


def resolve_mesh(uri: str, package_path: PackagePath) -> Path | None:
    """The file a URDF mesh ``filename`` names, or None when it cannot be found."""
    if uri.startswith("package://"):
        pkg, _, rel = uri[len("package://"):].partition("/")
        try:
            return Path(package_path.find_path(pkg)) / rel
        except PackageNotFoundError:
            return None
    path = Path(uri[len("file://"):] if uri.startswith("file://") else uri)
    return path if path.is_absolute() else None
