"""The shared-memory block between the RT driver and the controller manager.

One POSIX shared-memory segment per robot, ``/dev/shm/plem_<robot>`` (``shm_open`` name
``/plem_<robot>``), created and removed by the RT driver. The layout is fixed for a DOF ``n``;
every field is little-endian at the offset below, float64 unless noted. A C or C++ client can
be written from this table alone.

Header (offset 0, 128 bytes)::

    off  type  field
      0  u64   magic = 0x004D48534D454C50 ("PLEMSHM\\0")
      8  u32   layout_version = 1
     12  u32   dof (n)
     16  u64   owner_pid (the RT driver)
     24  u64   driver_cycle (incremented every loop cycle)
     32  u64   driver_heartbeat_ns (CLOCK_MONOTONIC of the last cycle)
     40  u64   controller_heartbeat_ns (CLOCK_MONOTONIC; written by the controller only)
     48  u64   controller_pid
     56  u64   segment_size (bytes)
     64  f64   rate_hz (the driver's loop rate)
     72  u64   owner_start_ticks (field 22 of /proc/<owner_pid>/stat; detects pid reuse)
     80  ...   reserved (zero) up to 128

State block (offset 128; written by the RT driver only)::

     +0  u64   seq (sequence lock)
     +8  u64   stamp_ns (CLOCK_MONOTONIC)
    +16  f64   wall_time (seconds since the epoch)
    +24  u64   cycle
    +32  u32   mode (0 BRAKED, 1 TRAJECTORY, 2 FREEDRIVE, 3 FAULT, 4 ESTOP)
    +36  u32   fault_code (plem_runtime.bus.messages.FaultCode)
    +40  u32   flags (bit 0: accepting commands, bit 1: watchdog holding)
    +44  u32   reserved
    +48  f64[n] position (rad or m), then f64[n] velocity, then f64[n] effort
    size 48 + 24 n, rounded up to a multiple of 64

Command block (offset 128 + state block size; written by the controller only)::

     +0  u64   seq (sequence lock)
     +8  u64   stamp_ns (CLOCK_MONOTONIC)
    +16  u64   sequence (incremented by the writer on every command)
    +24  u32   interfaces (bit 0 position, 1 velocity, 2 acceleration, 3 effort)
    +28  u32   reserved
    +32  f64[n] position, then velocity, acceleration, effort
    size 32 + 32 n, rounded up to a multiple of 64

Sequence lock, one writer per block: the writer stores ``seq + 1`` (odd), writes the body,
then stores ``seq + 2`` (even). A reader reads ``seq``, retries while it is odd, reads the
body, and accepts it when ``seq`` is unchanged; it gives up after :data:`MAX_RETRIES`. A writer
that finds ``seq`` odd (the last writer died between its two stores) writes the body under
that odd value and ends it even: the lock heals with the next writer's first write. The
``seq`` store is one aligned 8-byte store (a ``memoryview.cast('Q')`` item): ``struct.pack_into``
would zero the bytes first and make a torn read look valid. x86-64 keeps stores in order; on
weakly ordered CPUs a C client needs release/acquire fences around the body.

Lifecycle: the driver creates the segment atomically (it is filled under a temporary name and
hard-linked into place, so no reader ever sees a half-made header) and removes it on every exit
path. The temporary file's pages are reserved before it is mapped (``posix_fallocate``): a
full ``/dev/shm`` is an IpcError naming the bytes needed and free, never a SIGBUS at the first
store into the mapping, and the temporary file is removed on every failure path (as are those
of drivers of this robot that died between the two steps). A segment whose owner is dead (its
pid gone, or reused by another process) is reported and reclaimed; one whose owner is alive is
never taken over. A segment file that another user owns, or that is not a regular file (a
link, a FIFO), is never read, reused nor removed, whoever this driver runs as (root too): the
error names its owner and how to remove it. Clients attach with their DOF and are refused on
a DOF or layout-version mismatch, and on a segment another user owns.
"""

from __future__ import annotations

import errno
import math
import mmap
import os
import pwd
import re
import stat
import struct
import time
from dataclasses import dataclass
from pathlib import Path

from plem_runtime import key_chunks
from plem_runtime.errors import IpcError
from plem_runtime.supported_dofs import SUPPORTED_DOFS

MAGIC = int.from_bytes(b"PLEMSHM\0", "little")
LAYOUT_VERSION = 1
HEADER_SIZE = 128
SHM_DIR = Path("/dev/shm")
MAX_RETRIES = 64

MODE_CODES = ("BRAKED", "TRAJECTORY", "FREEDRIVE", "FAULT", "ESTOP")
IF_POSITION, IF_VELOCITY, IF_ACCELERATION, IF_EFFORT = 1, 2, 4, 8
FLAG_ACCEPTING, FLAG_WATCHDOG = 1, 2

_HEADER = struct.Struct("<QIIQQQQQQdQ")  # up to offset 80


def _round64(n: int) -> int:
    return (n + 63) // 64 * 64


def segment_name(robot: str) -> str:
    """The shm name (file under /dev/shm) of a robot's segment: ``plem_<robot>``, the robot
    name as it is. A name that is no key chunk (plem_runtime.key_chunks) is refused, never
    folded into another: ``a/b``, ``a*b`` and ``a_b`` were one segment, so one robot's
    controller wrote into another's commands. The launch, the bus and the client refuse
    such a name first; this is the last check before a file is named after it."""
    key_chunks.check(robot, "robot name", error=IpcError,
                     how="Give the robot a name of letters, digits and '_' (robot_name:=)")
    return f"plem_{robot}"


def process_start_ticks(pid: int) -> int | None:
    """Field 22 of /proc/<pid>/stat (start time in clock ticks), None if no such process."""
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(raw.rsplit(")", 1)[1].split()[19])


def user_name(uid: int) -> str:
    """``name (uid N)``, or ``uid N`` for a uid without a name."""
    try:
        return f"{pwd.getpwuid(uid).pw_name} (uid {uid})"
    except KeyError:
        return f"uid {uid}"


def foreign_file_error(robot: str, path: Path, st: os.stat_result) -> IpcError | None:
    """The error for a segment file this process must not use (another user's, or not a
    regular file), None when it is this user's own regular file."""
    me = os.geteuid()
    if not stat.S_ISREG(st.st_mode):
        kind = "a symbolic link" if stat.S_ISLNK(st.st_mode) else \
            "a FIFO" if stat.S_ISFIFO(st.st_mode) else "not a regular file"
        why = f"{path} is {kind}, owned by {user_name(st.st_uid)}: no RT driver made it"
    elif st.st_uid != me:
        why = f"{path} belongs to {user_name(st.st_uid)}, not to {user_name(me)}; whether " \
              "that user's RT driver still runs cannot be told from here, and its contents " \
              "are not to be trusted"
    else:
        return None
    return IpcError(
        f"The shared-memory segment of robot '{robot}' is not this user's",
        what=f"{path} made by an RT driver of this user ({user_name(me)}), or no such file",
        why=why,
        how=f"If no RT driver of that user runs for robot '{robot}', remove it as that user "
            f"or as root (sudo rm {path}); or give this robot another robot_name:=")


def _reserve(fd: int, size: int) -> None:
    """Allocate the file's pages now, so that a full tmpfs fails here (ENOSPC) and never as
    a SIGBUS at a store into the mapping (ftruncate alone makes a sparse file)."""
    try:
        os.posix_fallocate(fd, 0, size)
    except OSError as exc:
        if exc.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
            raise
        os.ftruncate(fd, size)  # a filesystem without fallocate: write the pages instead
        written = os.pwrite(fd, bytes(size), 0)
        if written != size:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)) from None


def space_error(robot: str, directory: Path, size: int, exc: OSError) -> IpcError:
    """The WHAT/WHY/HOW of a segment that did not fit (or could not be made) in
    ``directory``."""
    try:
        st = os.statvfs(directory)
        free, total = st.f_bavail * st.f_frsize, st.f_blocks * st.f_frsize
        room = f"{free} bytes free of {total}"
    except OSError:
        room = "its free space unknown"
    page = mmap.PAGESIZE
    needed = (size + page - 1) // page * page
    if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.ENOMEM):
        return IpcError(
            f"No room for the shared-memory segment of robot '{robot}' in {directory}",
            what=f"{size} bytes ({needed} bytes in {page}-byte pages) free in {directory} "
                 "for the RT driver's segment",
            why=f"{directory} is full: {room} ({exc.strerror or exc})",
            how=f"Free space in {directory} (ls -la {directory}: remove what you know is "
                f"stale), or make it larger (mount -o remount,size=64M {directory}; in a "
                "container: --shm-size=64m)")
    return IpcError(
        f"Cannot create the shared-memory segment of robot '{robot}' in {directory}",
        what=f"A {size}-byte file this user can create in {directory}",
        why=f"{exc.strerror or exc} ({room})",
        how=f"Check {directory}: it must be a tmpfs this user may write in (mode 1777, as "
            "/dev/shm is by default)")


def remove_stale_temporaries(name: str, directory: Path | None = None) -> list[Path]:
    """Remove the temporary files (``.<name>.tmp-<pid>``) of this user's drivers of this
    segment that died between creating and linking one."""
    directory = directory or SHM_DIR
    removed = []
    pattern = re.compile(rf"^\.{re.escape(name)}\.tmp-(\d+)$")
    try:
        entries = list(directory.iterdir())
    except OSError:
        return removed
    for entry in entries:
        m = pattern.match(entry.name)
        if m is None or int(m.group(1)) == os.getpid() or process_start_ticks(int(m.group(1))):
            continue
        try:
            if entry.lstat().st_uid == os.geteuid():
                entry.unlink()
                removed.append(entry)
        except OSError:
            pass
    return removed


def owner_alive(pid: int, start_ticks: int) -> bool:
    if pid <= 0:
        return False
    ticks = process_start_ticks(pid)
    return ticks is not None and (start_ticks == 0 or ticks == start_ticks)


@dataclass(frozen=True)
class Layout:
    """Offsets and sizes for a DOF."""

    dof: int

    @property
    def state_offset(self) -> int:
        return HEADER_SIZE

    @property
    def state_size(self) -> int:
        return _round64(48 + 24 * self.dof)

    @property
    def command_offset(self) -> int:
        return HEADER_SIZE + self.state_size

    @property
    def command_size(self) -> int:
        return _round64(32 + 32 * self.dof)

    @property
    def size(self) -> int:
        return self.command_offset + self.command_size


class StateSample:
    """One read of the state block (preallocated; :meth:`StateBlock.read` fills it)."""

    __slots__ = ("stamp_ns", "wall_time", "cycle", "mode", "fault", "flags", "position",
                 "velocity", "effort")

    def __init__(self, dof: int) -> None:
        self.stamp_ns = 0
        self.wall_time = 0.0
        self.cycle = 0
        self.mode = 0
        self.fault = 0
        self.flags = 0
        self.position: tuple[float, ...] = (0.0,) * dof
        self.velocity: tuple[float, ...] = (0.0,) * dof
        self.effort: tuple[float, ...] = (0.0,) * dof


class CommandSample:
    __slots__ = ("stamp_ns", "sequence", "interfaces", "position", "velocity", "acceleration",
                 "effort")

    def __init__(self, dof: int) -> None:
        self.stamp_ns = 0
        self.sequence = 0
        self.interfaces = 0
        self.position: tuple[float, ...] = (0.0,) * dof
        self.velocity: tuple[float, ...] = (0.0,) * dof
        self.acceleration: tuple[float, ...] = (0.0,) * dof
        self.effort: tuple[float, ...] = (0.0,) * dof


class _Block:
    def __init__(self, buf: memoryview, words: memoryview, offset: int, fmt: struct.Struct,
                 dof: int) -> None:
        self._buf = buf
        self._words = words
        self._seq = offset // 8
        self._body = offset + 8
        self._fmt = fmt
        self.dof = dof

    def _write(self, values: tuple) -> None:
        words, i = self._words, self._seq
        seq = words[i]
        if not seq & 1:
            seq += 1
            words[i] = seq  # odd: a write is in progress (one aligned 8-byte store)
        # else the last writer died between its two stores: the lock is odd already, and
        # this write ends it even (continuing from odd, every later write ended odd: 0 of
        # 1000 reads were accepted, and the body was read while being written)
        self._fmt.pack_into(self._buf, self._body, *values)
        words[i] = seq + 1

    def _read(self) -> tuple | None:
        words, i = self._words, self._seq
        for _ in range(MAX_RETRIES):
            s1 = words[i]
            if s1 & 1:
                continue
            values = self._fmt.unpack_from(self._buf, self._body)
            if words[i] == s1:
                return values
        return None

    @property
    def seq(self) -> int:
        return self._words[self._seq]


class StateBlock(_Block):
    def write(self, stamp_ns: int, wall_time: float, cycle: int, mode: int, fault: int,
              flags: int, position, velocity, effort) -> None:
        self._write((stamp_ns, wall_time, cycle, mode, fault, flags, 0,
                     *position, *velocity, *effort))

    def read(self, out: StateSample) -> bool:
        """Fill ``out``; False when no consistent read was possible (writer too busy)."""
        v = self._read()
        if v is None:
            return False
        n = self.dof
        out.stamp_ns, out.wall_time, out.cycle, out.mode, out.fault, out.flags = v[:6]
        out.position = v[7:7 + n]
        out.velocity = v[7 + n:7 + 2 * n]
        out.effort = v[7 + 2 * n:7 + 3 * n]
        return True


class CommandBlock(_Block):
    def write(self, stamp_ns: int, sequence: int, interfaces: int, position, velocity,
              acceleration, effort) -> None:
        self._write((stamp_ns, sequence, interfaces, 0,
                     *position, *velocity, *acceleration, *effort))

    def read(self, out: CommandSample) -> bool:
        v = self._read()
        if v is None:
            return False
        n = self.dof
        out.stamp_ns, out.sequence, out.interfaces = v[:3]
        out.position = v[4:4 + n]
        out.velocity = v[4 + n:4 + 2 * n]
        out.acceleration = v[4 + 2 * n:4 + 3 * n]
        out.effort = v[4 + 3 * n:4 + 4 * n]
        return True


def dof_error(robot: str, dof: int) -> IpcError:
    supported = ", ".join(map(str, SUPPORTED_DOFS))
    return IpcError(
        f"The RT driver is not built for {dof} DOF",
        what=f"A robot whose DOF is one the RT driver is built for ({supported})",
        why=f"Robot '{robot}' has {dof} actuated joints",
        how="Robots with 8+ DOF require a custom build of the RT driver: add the DOF to "
            "SUPPORTED_DOFS in plem_runtime/supported_dofs.py (spec: IPC Compatibility)",
    )


def _reclaim_stale(robot: str, path: Path, dof: int, layout: Layout, log) -> tuple | None:
    """Make way for a new segment at ``path``: raise IpcError when a live driver owns it or
    when it is not this user's regular file; remove a stale one (its owner dead), returning
    the positions its driver last wrote (None: none, or no stale segment)."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise space_error(robot, SHM_DIR, layout.size, exc) from None
    # another user's (or a link, a FIFO): never read, reused nor removed
    foreign = foreign_file_error(robot, path, st)
    if foreign is not None:
        raise foreign
    existing = inspect_segment(path)
    if existing is None:
        return None
    pid, _, alive = existing
    if alive:
        raise IpcError(
            f"Robot '{robot}' already has a running RT driver",
            what="One RT driver per robot (one shared-memory segment)",
            why=f"{path} is owned by the live process {pid}",
            how="Stop that driver first, or give this robot another robot_name:=",
        )
    if log is not None:
        if pid:
            log.warning("reclaiming stale shared-memory segment %s left by pid %s "
                        "(no longer running)", path, pid)
        else:
            log.warning("reclaiming stale shared-memory segment %s (not a PLEM "
                        "segment: no valid header; this user's file)", path)
    left = last_positions(path, dof)
    try:
        path.unlink()
    except FileNotFoundError:
        pass
    except OSError as exc:
        raise IpcError(
            f"Cannot remove the stale segment of robot '{robot}'",
            what=f"A stale {path} this user may remove",
            why=f"{exc.strerror or exc}",
            how=f"Remove it as its owner or as root (sudo rm {path})") from None
    return left


def _create_linked(robot: str, name: str, path: Path, dof: int, rate_hz: float,
                   layout: Layout) -> tuple[int, mmap.mmap] | None:
    """Fill a new segment under a temporary name (its pages reserved, its header written)
    and hard-link it to ``path``; returns its (fd, mapping), or None when another driver
    linked one there first. The temporary file is removed on every path."""
    remove_stale_temporaries(name)
    tmp = SHM_DIR / f".{name}.tmp-{os.getpid()}"
    try:
        tmp.unlink()  # this pid's own, from a driver of this pid that died
    except FileNotFoundError:
        pass
    except OSError as exc:
        raise space_error(robot, SHM_DIR, layout.size, exc) from None
    try:
        fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o660)
    except OSError as exc:
        raise space_error(robot, SHM_DIR, layout.size, exc) from None
    mm = None
    try:
        try:
            _reserve(fd, layout.size)  # ENOSPC here, not a SIGBUS at the first store
            mm = mmap.mmap(fd, layout.size)
        except OSError as exc:
            raise space_error(robot, SHM_DIR, layout.size, exc) from None
        ticks = process_start_ticks(os.getpid()) or 0
        _HEADER.pack_into(mm, 0, MAGIC, LAYOUT_VERSION, dof, os.getpid(), 0, 0, 0, 0,
                          layout.size, float(rate_hz), ticks)
        try:
            os.link(tmp, path)  # atomic: fails if another driver got there first
        except FileExistsError:
            mm.close()
            os.close(fd)
            return None
        except OSError as exc:
            raise space_error(robot, SHM_DIR, layout.size, exc) from None
    except BaseException:
        if mm is not None and not mm.closed:
            mm.close()
        try:
            os.close(fd)
        except OSError:
            pass
        raise
    finally:
        try:
            tmp.unlink()  # on every path: linked into place, or given up
        except OSError:
            pass
    return fd, mm


class Segment:
    """A mapped segment. Use :meth:`create` (the driver) or :meth:`attach` (a client), as a
    context manager; leaving it releases every view and, for the creator, removes the file."""

    def __init__(self, robot: str, path: Path, fd: int, mm: mmap.mmap, layout: Layout,
                 owner: bool) -> None:
        self.robot, self.path, self.layout, self.owner = robot, path, layout, owner
        self._fd, self._mm = fd, mm
        self._ino = os.fstat(fd).st_ino
        self.buf = memoryview(mm)
        self.words = self.buf.cast("Q")
        n = layout.dof
        self.state = StateBlock(self.buf, self.words, layout.state_offset,
                                struct.Struct(f"<QdQIIII{3 * n}d"), n)
        self.command = CommandBlock(self.buf, self.words, layout.command_offset,
                                    struct.Struct(f"<QQII{4 * n}d"), n)
        self._closed = False
        #: the last measured positions in a stale segment this one replaced (a driver that
        #: died without cleaning up): where the arm was, for a simulated backend to resume
        self.inherited_positions: tuple[float, ...] | None = None

    # header fields ----------------------------------------------------------------------
    @property
    def dof(self) -> int:
        return self.layout.dof

    def header(self) -> tuple:
        return _HEADER.unpack_from(self.buf, 0)

    @property
    def owner_pid(self) -> int:
        return self.words[2]

    @property
    def driver_cycle(self) -> int:
        return self.words[3]

    @property
    def driver_heartbeat_ns(self) -> int:
        return self.words[4]

    def beat_driver(self, cycle: int, now_ns: int) -> None:
        self.words[3] = cycle
        self.words[4] = now_ns

    @property
    def controller_heartbeat_ns(self) -> int:
        return self.words[5]

    def beat_controller(self, now_ns: int) -> None:
        self.words[5] = now_ns

    def set_controller_pid(self, pid: int) -> None:
        self.words[6] = pid

    def claim_writer(self) -> None:
        """Become the one writer of the command block, or raise IpcError naming the live
        writer. An exclusive lock on the segment file (flock, on this attachment's own open
        file): the kernel releases it when the writer's process dies or detaches, so a
        restarted controller manager claims it again, and a second launch with the same
        robot_name never writes into this robot's commands (it drove the first robot's arm:
        the arm reversed and froze)."""
        import fcntl

        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = self.words[6]
            raise IpcError(
                f"Robot '{self.robot}' is already commanded by another controller manager",
                what="One writer of the robot's command block (one controller manager per "
                     "robot)",
                why=f"{self.path} is written by the live process {holder or '(unknown)'}",
                how="Stop the other launch of this robot, or give this one another "
                    "robot_name:=") from None
        self.set_controller_pid(os.getpid())

    @property
    def rate_hz(self) -> float:
        return struct.unpack_from("<d", self.buf, 64)[0]

    # lifecycle --------------------------------------------------------------------------
    @classmethod
    def create(cls, robot: str, dof: int, rate_hz: float, *, log=None) -> "Segment":
        """Create the robot's segment (the RT driver). Reclaims a stale one; refuses when a
        live driver owns it."""
        if dof not in SUPPORTED_DOFS:
            raise dof_error(robot, dof)
        name = segment_name(robot)
        path = SHM_DIR / name
        layout = Layout(dof)
        inherited = None
        for _ in range(3):
            left = _reclaim_stale(robot, path, dof, layout, log)
            inherited = left if left is not None else inherited
            made = _create_linked(robot, name, path, dof, rate_hz, layout)
            if made is None:
                continue  # another driver got there first: look again
            fd, mm = made
            seg = cls(robot, path, fd, mm, layout, owner=True)
            seg.inherited_positions = inherited
            return seg
        raise IpcError(f"Could not create the segment of robot '{robot}'",
                       what="Exclusive creation of the shared-memory segment",
                       why=f"{path} kept being recreated by another process",
                       how="Check for another RT driver for this robot")

    @classmethod
    def attach(cls, robot: str, dof: int) -> "Segment":
        """Attach to a running driver's segment with the client's DOF."""
        path = SHM_DIR / segment_name(robot)
        try:
            fd = os.open(path, os.O_RDWR | os.O_NOFOLLOW)
        except OSError as exc:
            if exc.errno != errno.ENOENT:  # a planted link (ELOOP), no permission
                try:
                    st = os.lstat(path)
                except OSError:
                    st = None
                problem = foreign_file_error(robot, path, st) if st is not None else None
                raise problem or IpcError(
                    f"Cannot open the segment of robot '{robot}'",
                    what=f"The shared-memory segment {path} of a running RT driver",
                    why=exc.strerror or str(exc),
                    how="Run the controller manager as the RT driver's user") from None
            raise IpcError(
                f"No RT driver is running for robot '{robot}'",
                what=f"The shared-memory segment {path} of a running RT driver",
                why="The segment does not exist",
                how="Start the RT driver (plem-launch starts it), or use the mock hardware "
                    "(mock_components/GenericSystem) to run without it") from None
        try:
            st = os.fstat(fd)
            foreign = foreign_file_error(robot, path, st)
            if foreign is not None:  # another user's file: its commands are not ours to read
                raise foreign
            size = st.st_size
            if size < HEADER_SIZE:
                raise IpcError(f"The segment of robot '{robot}' is not a PLEM segment",
                               what="A PLEM shared-memory header", why=f"{path} has {size} bytes",
                               how="Remove the file and restart the RT driver")
            mm = mmap.mmap(fd, size)
        except BaseException:
            os.close(fd)
            raise
        magic, version, seg_dof, pid = _HEADER.unpack_from(mm, 0)[:4]
        ticks = _HEADER.unpack_from(mm, 0)[10]
        problem = None
        if magic != MAGIC:
            problem = IpcError(f"The segment of robot '{robot}' is not a PLEM segment",
                               what="The PLEM magic number", why=f"{path} has magic {magic:#x}",
                               how="Remove the file and restart the RT driver")
        elif version != LAYOUT_VERSION:
            problem = IpcError(
                "Shared-memory layout version mismatch",
                what=f"Layout version {LAYOUT_VERSION} (this client)",
                why=f"The RT driver's segment has layout version {version}",
                how="Run the RT driver and the controller manager from the same plem-runtime "
                    "version")
        elif seg_dof != dof:
            problem = IpcError(
                "DOF mismatch between the URDF and the RT driver",
                what=f"The RT driver's DOF equals the URDF's ({dof})",
                why=f"The RT driver's segment is laid out for {seg_dof} DOF",
                how="Launch the RT driver and the controller manager from the same "
                    "description package (IPC DOF must match URDF DOF)")
        elif size < Layout(dof).size:
            problem = IpcError(f"The segment of robot '{robot}' is truncated",
                               what=f"{Layout(dof).size} bytes", why=f"{size} bytes",
                               how="Restart the RT driver")
        elif not owner_alive(pid, ticks):
            problem = IpcError(
                f"The RT driver of robot '{robot}' is not running",
                what="A segment owned by a live RT driver",
                why=f"{path} was left by pid {pid}, which is gone",
                how="Start the RT driver; it reclaims the stale segment")
        if problem is not None:
            mm.close()
            os.close(fd)
            raise problem
        return cls(robot, path, fd, mm, Layout(dof), owner=False)

    def close(self) -> None:
        """Release the views and the mapping; the creator also removes the file (only if it
        is still this segment, never a newer driver's)."""
        if self._closed:
            return
        self._closed = True
        for block in (self.state, self.command):
            block._buf = block._words = None
        self.words.release()
        self.buf.release()
        self._mm.close()
        try:
            if self.owner:
                try:
                    if os.stat(self.path).st_ino == self._ino:
                        self.path.unlink()
                except FileNotFoundError:
                    pass
        finally:
            os.close(self._fd)

    def unlink_if_ours(self) -> None:
        """Remove the file without touching the mapping (a last resort before a forced
        exit: other threads may still hold views)."""
        if self.owner:
            try:
                if os.stat(self.path).st_ino == self._ino:
                    self.path.unlink()
            except OSError:
                pass

    def __enter__(self) -> "Segment":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _no_follow(path, flags: int) -> int:
    """An opener that never follows a link planted in place of a segment."""
    return os.open(path, flags | os.O_NOFOLLOW)


def inspect_segment(path: Path) -> tuple[int, int, bool] | None:
    """(owner pid, owner start ticks, owner alive) of an existing segment, None if absent.
    A file too short or without the magic counts as owned by nobody (stale)."""
    try:
        with open(path, "rb", opener=_no_follow) as f:
            raw = f.read(HEADER_SIZE)
    except FileNotFoundError:
        return None
    except OSError:
        return (0, 0, False)
    if len(raw) < _HEADER.size:
        return (0, 0, False)
    fields = _HEADER.unpack_from(raw, 0)
    if fields[0] != MAGIC:
        return (0, 0, False)
    pid, ticks = fields[3], fields[10]
    return pid, ticks, owner_alive(pid, ticks)


def last_positions(path: Path, dof: int) -> tuple[float, ...] | None:
    """The measured positions in a (stale) segment's state block: None when the file is not
    a segment of this layout and DOF, or its last write was torn (the writer died in it)."""
    layout = Layout(dof)
    try:
        with open(path, "rb", opener=_no_follow) as f:
            raw = f.read(layout.size)
    except OSError:
        return None
    if len(raw) < layout.size or len(raw) < _HEADER.size:
        return None
    fields = _HEADER.unpack_from(raw, 0)
    if fields[0] != MAGIC or fields[1] != LAYOUT_VERSION or fields[2] != dof:
        return None
    seq = struct.unpack_from("<Q", raw, layout.state_offset)[0]
    if seq == 0 or seq & 1:
        return None
    values = struct.unpack_from(f"<QdQIIII{3 * dof}d", raw, layout.state_offset + 8)
    positions = tuple(values[7:7 + dof])
    return positions if all(math.isfinite(x) for x in positions) else None


def monotonic_ns() -> int:
    return time.monotonic_ns()
