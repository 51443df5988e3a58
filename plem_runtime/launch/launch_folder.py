"""The launch folder: ``/tmp/wim_launch_<timestamp>/``, one per launch, never shared.

It holds the expanded URDF (and SRDF), every auto-generated config under its spec name (so it
can be copied into the package's ``config/`` as it is), the resolved ``plan.json``, and
``logs/<component>.log``. ``PLEM_LAUNCH_ROOT`` moves the root (default ``/tmp``). The name is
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
launch still running (their ``supervisor.pid`` names a live process).
"""

from __future__ import annotations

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
DEFAULT_KEEP = 10
#: The launch folder's and logs/' mode, and every file's in them.
FOLDER_MODE = 0o700
FILE_MODE = 0o600
PLAN = "plan.json"


def root() -> Path:
    return Path(os.environ.get("PLEM_LAUNCH_ROOT", "/tmp"))


def _owner(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return f"uid {uid}"


def check_root(base: Path) -> Path:
    """``base`` resolved, once it and every folder above it are safe to create a private
    launch folder in: owned by this user or root, and not writable by others unless sticky.
    Raises PlemError naming the unsafe folder."""
    resolved = base.resolve()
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
    try:
        check_root(root())  # before anything is made in it
        root().mkdir(mode=FOLDER_MODE, parents=True, exist_ok=True)
        base = check_root(root())
    except OSError as exc:
        raise PlemError(f"Cannot create the launch root {root()}",
                        what="A launch root (PLEM_LAUNCH_ROOT, default /tmp) this user can "
                             "create folders in", why=exc.strerror or str(exc),
                        how="Set PLEM_LAUNCH_ROOT to a folder of your own") from None
    stamp = time.strftime("%Y%m%d_%H%M%S", time.localtime(now))
    for n in range(1, 1000):
        path = base / (f"{PREFIX}{stamp}" + (f"_{n}" if n > 1 else ""))
        try:
            path.mkdir(mode=FOLDER_MODE)  # private from its first instant (umask only narrows)
        except FileExistsError:  # ours from another launch, or planted: never reused
            continue
        (path / "logs").mkdir(mode=FOLDER_MODE)
        write_atomic(path / "supervisor.pid", f"{os.getpid()}\n", FILE_MODE)
        prune(keep=int(os.environ.get("PLEM_LAUNCH_KEEP", DEFAULT_KEEP)), current=path)
        return path
    raise OSError(f"could not create a launch folder under {base}")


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
    write_atomic(folder / PLAN, _encode(plan.for_component(None)), FILE_MODE)
    private = set()
    for name, component in plan.components.items():
        path = plan_file(folder, component)
        if path.name != PLAN:
            write_atomic(path, _encode(plan.for_component(name)), FILE_MODE)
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
    base = root().resolve()
    try:
        folders = sorted((p for p in base.iterdir() if p.name.startswith(PREFIX) and _ours(p)),
                         key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return []
    removed = []
    for path in folders[keep:]:
        if path == current or _in_use(path):
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed.append(path)
    return removed
