"""The launch folder: ``/tmp/wim_launch_<timestamp>/``, one per launch, never shared.

It holds the expanded URDF (and SRDF), every auto-generated config under its spec name (so it
can be copied into the package's ``config/`` as it is), the resolved ``plan.json``, and
``logs/<component>.log``. ``PLEM_LAUNCH_ROOT`` moves the root (default ``/tmp``; empty means
the default, and a relative one is made absolute against the working directory of
``plem-launch``, since every component works in the launch folder). The name is
``wim_launch_<YYYYmmdd_HHMMSS>`` with ``_2``, ``_3``, ... when two launches start in the same
second (the folder is created atomically, so they never share one).

It is private: the folder (and ``logs/``) is created 0700 in one ``mkdir``, so no other local
user can read it or plant a file in it, and every file the launch writes into it is 0600
(:data:`FILE_MODE`; a component's log may hold what it printed). The root must not let
another user swap the folder for one of theirs: :func:`check_root` refuses a root (or any
folder above it) that another user owns, or that others may write without the sticky bit
(``/tmp`` is sticky: others may create there, never rename or remove what is ours).

``plan.json`` holds no secret (plem_runtime.secrets); a component with secret parameters
reads ``plan.<component>.json`` (:func:`plan_file`), which holds its own only, and is
removed when the launch ends (:func:`remove_private_plans`).

Old folders do not pile up: after creating one, the oldest ``wim_launch_*`` folders of this
user beyond the newest ``PLEM_LAUNCH_KEEP`` (default 10) are removed, except those of a
launch still running (their ``supervisor.pid`` names a live process). ``PLEM_LAUNCH_KEEP`` is
a whole number, 1 or more (empty means the default); anything else is refused before anything
is made. ``plem-launch --print`` makes no folder, so it prunes none.

A launch folder is whole or gone: a filesystem that is full or read-only, a root below a
file, or a launch error found once the folder was made (:func:`discard`) leaves nothing
behind, and each is a WHAT/WHY/HOW error (:func:`folder_error`) naming the folder and the
cause, never an internal error.
"""

from __future__ import annotations

import errno
import os
import pwd
import shutil
import stat
import time
from pathlib import Path

import msgspec

from plem_runtime.atomicio import write_atomic
from plem_runtime.errors import PlemError
from plem_runtime.plan import ComponentPlan, LaunchPlan

PREFIX = "wim_launch_"
DEFAULT_ROOT = "/tmp"
DEFAULT_KEEP = 10
#: The launch folder's and logs/' mode, and every file's in them.
FOLDER_MODE = 0o700
FILE_MODE = 0o600
PLAN = "plan.json"


def root() -> Path:
    """``PLEM_LAUNCH_ROOT``, absolute: empty means the default (``/tmp``), and a relative
    one is taken from this process's working directory (its components work in the launch
    folder, where it would name another place)."""
    return Path(os.path.abspath(os.environ.get("PLEM_LAUNCH_ROOT") or DEFAULT_ROOT))


def keep_count() -> int:
    """``PLEM_LAUNCH_KEEP``: how many launch folders pruning keeps (this launch's among
    them), a whole number from 1; empty means :data:`DEFAULT_KEEP`."""
    raw = os.environ.get("PLEM_LAUNCH_KEEP", "")
    if raw == "":
        return DEFAULT_KEEP
    if raw.isascii() and raw.isdigit() and int(raw) >= 1:
        return int(raw)
    raise PlemError(f"PLEM_LAUNCH_KEEP={raw!r} is not a count of launch folders",
                    what="PLEM_LAUNCH_KEEP: how many launch folders to keep, a whole number "
                         f"from 1 (this launch's counts; default {DEFAULT_KEEP})",
                    why=f"Got {raw!r}",
                    how=f"Set PLEM_LAUNCH_KEEP={DEFAULT_KEEP} (or unset it for the default)")


#: What to do about an OSError of the launch folder, by errno.
_FIXES = {
    errno.ENOSPC: "Free space on that filesystem (df {root}; PLEM_LAUNCH_KEEP=2 keeps fewer "
                  "old launch folders), or set PLEM_LAUNCH_ROOT to a folder on another one",
    errno.EDQUOT: "Free space within your quota (quota -s), or set PLEM_LAUNCH_ROOT to a "
                  "folder on another filesystem",
    errno.EROFS: "Set PLEM_LAUNCH_ROOT to a folder on a writable filesystem (under systemd "
                 "with ProtectSystem=strict: one of ReadWritePaths=)",
    errno.EACCES: "Set PLEM_LAUNCH_ROOT to a folder this user may write in",
    errno.EPERM: "Set PLEM_LAUNCH_ROOT to a folder this user may write in",
    errno.ENOTDIR: "Set PLEM_LAUNCH_ROOT to a folder: a part of {root} is a file",
    errno.ENAMETOOLONG: "Set PLEM_LAUNCH_ROOT to a shorter path",
    errno.ELOOP: "Set PLEM_LAUNCH_ROOT to a path without a loop of symbolic links",
}


def folder_error(where: Path, action: str, exc: OSError) -> PlemError:
    """The WHAT/WHY/HOW of an OSError while making or filling a launch folder."""
    base = root()
    how = _FIXES.get(exc.errno, "Check that folder, or set PLEM_LAUNCH_ROOT to a folder of "
                                "your own (e.g. ~/.cache/plem)").format(root=base)
    return PlemError(f"Cannot {action} in the launch root {base}",
                     what="A launch root (PLEM_LAUNCH_ROOT, default /tmp) on a writable "
                          "filesystem with room for the launch folder (the expanded URDF, "
                          "the generated configs, the plan and the logs)",
                     why=f"{where}: {exc.strerror or exc}", how=how, file=str(where))


def discard(folder: Path | None) -> None:
    """Remove a launch folder this launch made and cannot use (nothing has started in it)."""
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


def write(folder: Path, name: str, text: str) -> Path:
    """``folder/name`` written atomically (0600); an OSError becomes :func:`folder_error`."""
    path = folder / name
    try:
        write_atomic(path, text, FILE_MODE)
    except OSError as exc:
        raise folder_error(path, f"write {name}", exc) from None
    return path


def _owner(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return f"uid {uid}"


def check_root(base: Path) -> Path:
    """``base`` resolved, once it and every folder above it are safe to create a private
    launch folder in: owned by this user or root, and not writable by others unless sticky.
    Raises PlemError naming the unsafe folder."""
    try:
        resolved = base.resolve()
    except (OSError, RuntimeError) as exc:  # a loop of links (RuntimeError before 3.13)
        raise PlemError(f"The launch root {base} cannot be resolved",
                        what="A launch root (PLEM_LAUNCH_ROOT, default /tmp) that names a "
                             "folder", why=str(exc), how=_FIXES[errno.ELOOP]) from None
    me = os.geteuid()
    for folder in (resolved, *resolved.parents):
        try:
            st = folder.stat()
        except FileNotFoundError:  # not made yet: what it will be made in is checked
            continue
        if st.st_uid not in (0, me):
            why = f"{folder} is owned by {_owner(st.st_uid)}, who could replace the launch " \
                  "folder with one of their own"
            fix = f"chown {_owner(me)} {folder}"
        elif st.st_mode & 0o022 and not st.st_mode & stat.S_ISVTX:
            why = f"{folder} is writable by others (mode {stat.S_IMODE(st.st_mode):o}, not " \
                  "sticky), who could rename the launch folder and plant one of their own"
            fix = f"chmod go-w {folder}"
        else:
            continue
        raise PlemError(f"The launch root {base} is not safe",
                        what="A launch root (PLEM_LAUNCH_ROOT, default /tmp) that only this "
                             f"user ({_owner(me)}) or root can change, or a sticky one as /tmp",
                        why=why,
                        how="Use a folder of your own (mode 700), e.g. "
                            f"PLEM_LAUNCH_ROOT=~/.cache/plem, or fix this one: {fix}")
    return resolved


def create(now: float | None = None) -> Path:
    """A new launch folder, private, with ``logs/`` and ``supervisor.pid``; then the oldest
    beyond :func:`keep_count` are pruned. Raises PlemError (nothing made) on any fault."""
    keep = keep_count()  # before anything is made: a bad count leaves no folder behind
    try:
        check_root(root())  # before anything is made in it
        root().mkdir(mode=FOLDER_MODE, parents=True, exist_ok=True)
        base = check_root(root())
    except OSError as exc:
        raise PlemError(f"Cannot create the launch root {root()}",
                        what="A launch root (PLEM_LAUNCH_ROOT, default /tmp) this user can "
                             "create folders in", why=exc.strerror or str(exc),
                        how=_FIXES.get(exc.errno, "Set PLEM_LAUNCH_ROOT to a folder of your "
                                                  "own").format(root=root())) from None
    stamp = time.strftime("%Y%m%d_%H%M%S", time.localtime(now))
    for n in range(1, 1000):
        path = base / (f"{PREFIX}{stamp}" + (f"_{n}" if n > 1 else ""))
        try:
            path.mkdir(mode=FOLDER_MODE)  # private from its first instant (umask only narrows)
        except FileExistsError:  # ours from another launch, or planted: never reused
            continue
        except OSError as exc:
            raise folder_error(path, "create a launch folder", exc) from None
        try:
            try:
                (path / "logs").mkdir(mode=FOLDER_MODE)
            except OSError as exc:
                raise folder_error(path / "logs", "create a launch folder", exc) from None
            write(path, "supervisor.pid", f"{os.getpid()}\n")
        except BaseException:
            discard(path)
            raise
        prune(keep=keep, current=path)
        return path
    raise PlemError(f"Cannot create a launch folder in the launch root {base}",
                    what=f"A free name {PREFIX}{stamp}[_N] for this launch",
                    why="999 folders of that second exist already",
                    how=f"Remove the {PREFIX}{stamp}* folders you do not need")


def plan_file(folder: Path, component: ComponentPlan | None = None) -> Path:
    """The plan ``component`` reads: its own when it has secret parameters, else the shared
    one (None: the shared one)."""
    if component is not None and component.enabled and component.holds_secrets:
        return folder / f"plan.{component.name}.json"
    return folder / PLAN


def _encode(plan: LaunchPlan) -> str:
    return msgspec.json.format(msgspec.json.encode(plan).decode(), indent=2) + "\n"


def write_plans(plan: LaunchPlan) -> None:
    """``plan.json`` without secrets, and each private plan (none without a folder)."""
    if not plan.launch_dir:
        return
    folder = Path(plan.launch_dir)
    write(folder, PLAN, _encode(plan.for_component(None)))
    private = set()
    for name, component in plan.components.items():
        path = plan_file(folder, component)
        if path.name != PLAN:
            write(folder, path.name, _encode(plan.for_component(name)))
            private.add(path)
    remove_private_plans(plan, keep=frozenset(private))  # --only= turned the others off


def remove_private_plans(plan: LaunchPlan, keep: frozenset[Path] = frozenset()) -> None:
    """Once the launch is over, nothing reads the private plans: the secrets stay only
    where the user keeps them."""
    if not plan.launch_dir:
        return
    for path in Path(plan.launch_dir).glob("plan.*.json"):
        if path not in keep:
            try:
                path.unlink()
            except OSError:
                pass


def _in_use(path: Path) -> bool:
    try:
        pid = int((path / "supervisor.pid").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _ours(path: Path) -> bool:
    """A real folder (not a link someone planted) of this user's."""
    try:
        st = path.lstat()
    except OSError:
        return False
    return stat.S_ISDIR(st.st_mode) and st.st_uid == os.geteuid()


def prune(keep: int, current: Path | None = None) -> list[Path]:
    """Remove this user's oldest launch folders beyond ``keep`` (never a running launch's,
    nor another user's: /tmp is shared)."""
    try:
        base = root().resolve()
        folders = sorted((p for p in base.iterdir() if p.name.startswith(PREFIX) and _ours(p)),
                         key=lambda p: p.stat().st_mtime, reverse=True)
    except (OSError, RuntimeError):  # (RuntimeError: a loop of links, before Python 3.13)
        return []
    removed = []
    for path in folders[keep:]:
        if path == current or _in_use(path):
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed.append(path)
    return removed
