"""Auto-discovery: which files of a description package are used (spec, "Auto-Discovery
Rules"), with no rule loosened.

- URDF: exactly one ``urdf/*.urdf.xacro`` (top level of ``urdf/`` only; ``urdf/inc/`` is for
  included files), or the ``urdf_file:=`` override.
- ros2_control: at least one ``urdf/*.ros2_control.xacro`` (required by the spec's table).
- SRDF: at most one ``srdf/*.srdf`` or ``srdf/*.srdf.xacro``, or ``srdf_file:=``.
- configs: the exact names ``config/joint_limits.yaml`` (required), ``controllers.yaml`` and
  ``kinematics.yaml``.
- ``PLEM_COMPAT_VERSION``: SemVer, compatible with this runtime (see :mod:`plem_runtime.description.compat`).

A common mistake gets a finding that names the fix (``urdf/robot.urdf`` -> "rename it to
``robot.urdf.xacro``").
"""

from __future__ import annotations

from pathlib import Path

import msgspec

from plem_runtime import PROTOCOL_VERSION
from plem_runtime.description.compat import is_compatible, parse_semver
from plem_runtime.description.findings import Finding, finding
from plem_runtime.description.package_path import Package

CONFIG_NAMES = ("joint_limits.yaml", "controllers.yaml", "kinematics.yaml")


class PackageFiles(msgspec.Struct, kw_only=True):
    """The files discovery chose, as absolute paths (None where there is none)."""

    package: str
    root: Path
    urdf: Path | None = None
    ros2_control: tuple[Path, ...] = ()
    srdf: Path | None = None
    joint_limits: Path | None = None
    controllers: Path | None = None
    kinematics: Path | None = None
    compat_version: str | None = None
    urdf_overridden: bool = False
    srdf_overridden: bool = False

    def display(self, path: Path | None) -> str | None:
        """``path`` relative to the package root when inside it, for messages."""
        if path is None:
            return None
        try:
            return str(path.relative_to(self.root))
        except ValueError:
            return str(path)


def _list(folder: Path) -> list[Path] | None:
    """Files directly in ``folder`` (sorted), [] when it does not exist, None if unreadable."""
    try:
        if not folder.is_dir():
            return []
        return sorted(p for p in folder.iterdir() if p.is_file())
    except OSError:
        return None


def _unreadable(path: Path, pkg: str) -> Finding:
    return finding(
        "PLEM004", f"Cannot read {path.name}/ in package '{pkg}'",
        what="A readable folder", why=f"Listing '{path}' failed (permissions or a symlink loop)",
        how="Fix the folder's permissions or links", file=str(path))


def _override(value: str, kind: str, arg: str) -> tuple[Path | None, Finding | None]:
    path = Path(value).expanduser()
    try:
        ok = path.is_file()
    except OSError:
        ok = False
    if ok:
        return path.absolute(), None
    return None, finding(
        "PLEM110", f"{kind} override not found: {value}",
        what=f"{arg}:= names an existing {kind} file",
        why=f"'{value}' does not exist or is not a file",
        how=f"Fix the path given to {arg}:=, or drop the argument to auto-discover the "
            f"{kind} in the package")


def discover(pkg: Package, *, urdf_file: str | None = None, srdf_file: str | None = None
             ) -> tuple[PackageFiles, list[Finding]]:
    root = pkg.path
    files = PackageFiles(package=pkg.name, root=root)
    findings: list[Finding] = []
    urdf_dir = root / "urdf"
    urdf_listing = _list(urdf_dir)
    if urdf_listing is None:
        findings.append(_unreadable(urdf_dir, pkg.name))
        urdf_listing = []

    # URDF --------------------------------------------------------------------------------
    if urdf_file:
        files.urdf, f = _override(urdf_file, "URDF", "urdf_file")
        files.urdf_overridden = True
        if f:
            findings.append(f)
    else:
        tops = [p for p in urdf_listing if p.name.endswith(".urdf.xacro")]
        if len(tops) == 1:
            files.urdf = tops[0]
        elif len(tops) > 1:
            names = ", ".join(f"urdf/{p.name}" for p in tops)
            findings.append(finding(
                "PLEM102", f"Multiple URDF files found in package '{pkg.name}'",
                what="Auto-discovery expected exactly one .urdf.xacro file in urdf/ directory",
                why=f"Found {len(tops)} matching files: {names}",
                how="Keep one top-level urdf/*.urdf.xacro (rename included files to *.xacro "
                    "or move them to urdf/inc/), or choose one with urdf_file:=/path",
                file="urdf/"))
        else:
            findings.append(_no_urdf(pkg, root, urdf_listing))

    # ros2_control xacro ---------------------------------------------------------------------
    files.ros2_control = tuple(p for p in urdf_listing if p.name.endswith(".ros2_control.xacro"))
    if not files.ros2_control and not files.urdf_overridden:
        elsewhere = sorted(str(p.relative_to(root)) for p in _walk(root, ".ros2_control.xacro"))
        hint = f" (found {', '.join(elsewhere)}: move or wrap it in urdf/)" if elsewhere else ""
        findings.append(finding(
            "PLEM104", f"No ros2_control xacro in package '{pkg.name}'",
            what="urdf/<name>.ros2_control.xacro defines the hardware interface (a macro with "
                 "a prefix parameter) and is included by the URDF",
            why="Found no urdf/*.ros2_control.xacro" + hint,
            how="Create urdf/<name>.ros2_control.xacro with the spec's macro "
                "(`plem create-description` writes one) and include it from the URDF",
            file="urdf/"))

    # SRDF ----------------------------------------------------------------------------------
    if srdf_file:
        files.srdf, f = _override(srdf_file, "SRDF", "srdf_file")
        files.srdf_overridden = True
        if f:
            findings.append(f)
    else:
        srdf_listing = _list(root / "srdf")
        if srdf_listing is None:
            findings.append(_unreadable(root / "srdf", pkg.name))
            srdf_listing = []
        srdfs = [p for p in srdf_listing if p.name.endswith((".srdf", ".srdf.xacro"))]
        if len(srdfs) > 1:
            findings.append(finding(
                "PLEM103", f"Multiple SRDF files found in package '{pkg.name}'",
                what="At most one .srdf or .srdf.xacro file in srdf/",
                why="Found " + ", ".join(f"srdf/{p.name}" for p in srdfs),
                how="Keep one (rename included macros to *.xacro), or choose one with "
                    "srdf_file:=/path", file="srdf/"))
        elif srdfs:
            files.srdf = srdfs[0]

    # configs -------------------------------------------------------------------------------
    config_listing = _list(root / "config")
    if config_listing is None:
        findings.append(_unreadable(root / "config", pkg.name))
        config_listing = []
    present = {p.name: p for p in config_listing}
    files.joint_limits = present.get("joint_limits.yaml")
    files.controllers = present.get("controllers.yaml")
    files.kinematics = present.get("kinematics.yaml")
    for name in CONFIG_NAMES:
        if name in present:
            continue
        stem = name.rsplit(".", 1)[0]
        near = [p.name for p in config_listing if p.name != name and
                p.name.lower().replace("-", "_").startswith(stem) and
                p.name.lower().endswith((".yaml", ".yml"))]
        if near:
            findings.append(finding(
                "PLEM111", f"config/{near[0]} is not read: the expected name is config/{name}",
                what=f"Config discovery looks for the exact name config/{name}",
                why=f"Found config/{near[0]}", how=f"Rename it to config/{name}",
                file=f"config/{near[0]}"))
    if files.joint_limits is None:
        elsewhere = sorted(str(p.relative_to(root)) for p in _walk(root, "joint_limits.yaml"))
        hint = f"; found {', '.join(elsewhere[:4])} elsewhere in the package" if elsewhere else ""
        findings.append(finding(
            "PLEM109", f"No config/joint_limits.yaml in package '{pkg.name}'",
            what="config/joint_limits.yaml holds the safety limits of every actuated joint",
            why="The file does not exist" + hint,
            how="Create config/joint_limits.yaml in the spec's format (or copy the right "
                "vendor file there)", file="config/"))

    # PLEM_COMPAT_VERSION -----------------------------------------------------------------------
    findings += _compat(root, pkg, files)
    return files, findings


def _walk(root: Path, suffix: str, limit: int = 2000) -> list[Path]:
    """Files under ``root`` ending in ``suffix`` (bounded, symlink-loop safe)."""
    out: list[Path] = []
    seen = 0
    try:
        for path in root.rglob(f"*{suffix}"):
            seen += 1
            if seen > limit:
                break
            if path.is_file():
                out.append(path)
    except OSError:
        pass
    return out


def _no_urdf(pkg: Package, root: Path, listing: list[Path]) -> Finding:
    plain = [p for p in listing if p.name.endswith(".urdf")]
    xacros = [p for p in listing if p.name.endswith(".xacro")
              and not p.name.endswith(".ros2_control.xacro")]
    title = f"No URDF file found in package '{pkg.name}'"
    what = "Auto-discovery expected exactly one .urdf.xacro file in urdf/ directory"
    if len(plain) == 1 or (not plain and len(xacros) == 1):
        wrong = (plain or xacros)[0]
        stem = wrong.name[: -len(".urdf")] if wrong in plain else wrong.name[: -len(".xacro")]
        return finding(
            "PLEM101", title, what=what,
            why=f"Found 0 matching files, but found urdf/{wrong.name} (wrong extension)",
            how=f"Rename it to urdf/{stem}.urdf.xacro (a plain URDF is valid xacro), or use "
                "urdf_file:=/path launch argument", file=f"urdf/{wrong.name}")
    # The likeliest vendor top-level file first: one under a robots/ or urdf/ folder.
    elsewhere = sorted((str(p.relative_to(root)) for p in _walk(root, ".urdf.xacro")),
                       key=lambda s: ("robot" not in s and "urdf" not in s, len(s), s))
    if elsewhere:
        how = ("Create urdf/<name>.urdf.xacro as an argument-free wrapper that includes "
               f"{elsewhere[0]} and calls its macro with every argument set, or use "
               "urdf_file:=/path launch argument")
        why = f"Found 0 matching files in urdf/; found {', '.join(elsewhere[:4])} elsewhere"
    else:
        others = ", ".join(f"urdf/{p.name}" for p in plain + xacros)
        why = "Found 0 matching files" + (f" (urdf/ holds {others})" if others else
                                          ("" if (root / "urdf").is_dir()
                                           else " (there is no urdf/ directory)"))
        how = (f"Create urdf/{pkg.name.removesuffix('_description')}.urdf.xacro or use "
               "urdf_file:=/path launch argument")
    return finding("PLEM101", title, what=what, why=why, how=how, file="urdf/")


def _compat(root: Path, pkg: Package, files: PackageFiles) -> list[Finding]:
    path = root / "PLEM_COMPAT_VERSION"
    how_create = f"Create PLEM_COMPAT_VERSION holding the line {PROTOCOL_VERSION}"
    try:
        raw = path.read_bytes()[:256]
    except FileNotFoundError:
        return [finding(
            "PLEM106", f"No PLEM_COMPAT_VERSION in package '{pkg.name}'",
            what="A PLEM_COMPAT_VERSION file with the protocol version the package targets",
            why="The file does not exist", how=how_create, file="PLEM_COMPAT_VERSION")]
    except OSError as exc:
        return [finding(
            "PLEM004", "Cannot read PLEM_COMPAT_VERSION", what="A readable file",
            why=exc.strerror or str(exc), how="Fix its permissions",
            file="PLEM_COMPAT_VERSION")]
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        text = repr(raw[:20])
    try:
        parse_semver(text)
    except ValueError:
        return [finding(
            "PLEM107", "PLEM_COMPAT_VERSION is not a SemVer version",
            what="MAJOR.MINOR.PATCH, e.g. 1.0.0", why=f"Found {text[:40]!r}", how=how_create,
            file="PLEM_COMPAT_VERSION", line=1)]
    files.compat_version = text
    if not is_compatible(text):
        return [finding(
            "PLEM108", f"Package '{pkg.name}' targets protocol {text}, which this runtime "
                       "does not implement",
            what=f"Same MAJOR and a MINOR no newer than this runtime's protocol "
                 f"{PROTOCOL_VERSION}", why=f"PLEM_COMPAT_VERSION is {text}",
            how=f"Upgrade plem-runtime, or, if the package does not need newer features, set "
                f"PLEM_COMPAT_VERSION to {PROTOCOL_VERSION}", file="PLEM_COMPAT_VERSION", line=1)]
    return []
