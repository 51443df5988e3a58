"""rosbag2 recordings with MCAP storage: what ``plem record`` writes, ``plem reindex`` recovers
and ``plem plot``, ``plem play`` and the replay policy read (through
:func:`plem_runtime.recordings.recording.load_recording`).

- **Writing** is rosbags' (``rosbag2.Writer``): the bag folder, ``metadata.yaml`` (version 9),
  the MCAP file, CDR, and each topic's schema from rosbags' typestore of the ROS2 (Jazzy)
  message definitions. The one type that store lacks, control_msgs'
  JointTrajectoryControllerState, is registered here from its ``.msg`` definition.
- **Messages** are given in their ROS2 shapes (dicts, as the bridge sends them: ``plem
  record`` converts with :mod:`plem_runtime.ros2.conversions`), so a bag and a rosbridge
  client see the same fields. Which topics are latched (transient local) is the caller's
  word: the topic catalogue's for ``plem record``, the original's QoS for :func:`reindex`.
- **A crash loses at most the last second.** The open chunk is closed and flushed to disk
  every :data:`FLUSH_S`. A recording killed with SIGKILL has no summary and no
  ``metadata.yaml``; :func:`reindex` reads its complete records with mcap's stream reader
  (the MCAP recovery path) and writes the bag again, keeping the original beside it. SIGINT
  and SIGTERM finalise the bag.

rosbags and mcap are imported only here, and only when a command needs them.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from plem_runtime.errors import PlemError
from plem_runtime.ros2.topics import CONTROLLER_STATE, CONTROLLER_STATE_MSG

#: s between chunk flushes: what a SIGKILL can lose at most.
FLUSH_S = 1.0
STORE = "ROS2_JAZZY"
_DTYPES = {"bool": "bool", "byte": "uint8", "char": "uint8", "int8": "int8", "uint8": "uint8",
           "int16": "int16", "uint16": "uint16", "int32": "int32", "uint32": "uint32",
           "int64": "int64", "uint64": "uint64", "float32": "float32", "float64": "float64"}


def typestore():
    """rosbags' typestore of the ROS2 messages, with control_msgs' controller state."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(getattr(Stores, STORE))
    store.register(get_types_from_msg(CONTROLLER_STATE_MSG, CONTROLLER_STATE))
    return store


def build(store, msgtype: str, value: dict | None):
    """A rosbags message of ``msgtype`` from its ROS2 shape (a dict, as the bridge sends it):
    a missing field takes the ROS default (0, "", empty)."""
    import numpy as np
    from rosbags.interfaces import Nodetype

    def field(kind, detail, v):
        if kind == Nodetype.BASE:
            name = detail[0]
            if v is not None:
                return v
            return "" if name == "string" else False if name == "bool" else \
                0.0 if name.startswith("float") else 0
        if kind == Nodetype.NAME:
            return build(store, detail, v)
        (subkind, subdetail), size = detail
        if subkind == Nodetype.BASE and subdetail[0] != "string":
            arr = np.frombuffer(v, dtype=_DTYPES[subdetail[0]]) if \
                isinstance(v, (bytes, bytearray, memoryview)) else \
                np.asarray(v if v is not None else [], dtype=_DTYPES[subdetail[0]])
            if kind == Nodetype.ARRAY and arr.size != size:
                arr = np.zeros(size, dtype=arr.dtype) if v is None else arr
            return arr
        items = list(v or [])
        if kind == Nodetype.ARRAY and not items:
            items = [None] * size
        return [field(subkind, subdetail, x) for x in items]

    value = value or {}
    _, fields = store.fielddefs[msgtype]
    return store.types[msgtype](**{name: field(kind, detail, value.get(name))
                                   for name, (kind, detail) in fields})


def _latched_qos():
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    never = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)
    return [Qos(history=QosHistory.KEEP_LAST, depth=1, reliability=QosReliability.RELIABLE,
                durability=QosDurability.TRANSIENT_LOCAL, deadline=never, lifespan=never,
                liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=never,
                avoid_ros_namespace_conventions=False)]


def _writer_error(path: Path, why: str) -> PlemError:
    return PlemError(f"Cannot write the recording {path}", what="A new folder for the bag "
                     "(rosbag2: metadata.yaml and an MCAP file)", why=why,
                     how="Choose another --out, or remove the old folder")


def check_new(path: Path) -> None:
    """A user error unless ``path`` is free for a new bag (a bag is never overwritten)."""
    if path.exists():
        raise _writer_error(path, "It exists already (a bag is never overwritten)")


class BagWriter:
    """A rosbag2 bag with MCAP storage, written message by message (one thread).
    ``latched``: the topics a late subscriber gets the last message of (recorded with
    transient_local durability, as rosbag2 records them)."""

    def __init__(self, path: Path, *, robot: str = "", latched: Iterable[str] = ()) -> None:
        from rosbags.rosbag2 import (CompressionFormat, CompressionMode, StoragePlugin,
                                     Writer, WriterError)

        self.path = path
        self.store = typestore()
        self.latched = set(latched)
        check_new(path)
        try:
            self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
            # MCAP's own chunk compression (zstd), as rosbag2's MCAP presets have it
            self.writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            if robot:
                self.writer.set_custom_data("plem.robot", robot)
            self.writer.open()
        except (WriterError, OSError) as exc:
            raise _writer_error(path, getattr(exc, "strerror", None) or str(exc)) from None
        self.connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.closed = False
        self._last_ns = 0
        self._flushed = time.monotonic()

    def connection(self, topic: str, msgtype: str):
        conn = self.connections.get(topic)
        if conn is None:
            conn = self.writer.add_connection(
                topic, msgtype, typestore=self.store,
                offered_qos_profiles=_latched_qos() if topic in self.latched else ())
            self.connections[topic] = conn
            self.counts[topic] = 0
        return conn

    def write(self, topic: str, msgtype: str, value: dict, t_ns: int) -> None:
        """One message in its ROS2 shape; log times never go backwards."""
        self.write_raw(topic, msgtype, self.store.serialize_cdr(
            build(self.store, msgtype, value), msgtype), t_ns)

    def write_raw(self, topic: str, msgtype: str, data: bytes, t_ns: int) -> None:
        t_ns = max(t_ns, self._last_ns)
        self._last_ns = t_ns
        self.writer.write(self.connection(topic, msgtype), t_ns, data)
        self.counts[topic] += 1
        if time.monotonic() - self._flushed >= FLUSH_S:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and put it on disk: what a crash keeps. rosbags buffers a chunk
        until it reaches 1 MiB, which is seconds of joint states, so this closes it sooner
        (its storage's own close_chunk)."""
        storage = self.writer.storage
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()
        os.fsync(storage.bio.fileno())
        self._flushed = time.monotonic()

    def close(self) -> None:
        """Finalise: the MCAP summary and footer, then metadata.yaml."""
        self.closed = True
        self.writer.close()

    def discard(self) -> None:
        """Remove the bag (nothing was recorded)."""
        self.close()
        shutil.rmtree(self.path, ignore_errors=True)


# --- reading -----------------------------------------------------------------------------------
def is_bag(path: Path) -> bool:
    """A bag's folder (with its metadata.yaml or an MCAP file: a killed one has no
    metadata) or its MCAP file."""
    if path.suffix == ".mcap":
        return True
    return path.is_dir() and ((path / "metadata.yaml").exists() or any(path.glob("*.mcap")))


def _bag_folder(path: Path) -> Path:
    return path.parent if path.suffix == ".mcap" else path


def _not_finalised(folder: Path) -> PlemError:
    return PlemError(f"{folder} was not finalised", what="A rosbag2 folder with metadata.yaml",
                     why="The recording was killed before it could finish (no metadata.yaml)",
                     how=f"Recover what it holds: plem reindex {folder}", file=str(folder))


@dataclass
class BagMessage:
    topic: str
    msgtype: str
    log_time: int  # ns
    msg: Any  # a rosbags message (attributes as the ROS2 fields)


def read_bag(path: Path, topics: Callable[[str], bool] = lambda t: True
             ) -> tuple[dict, Iterator[BagMessage]]:
    """The bag's custom data and its messages in log-time order (rosbags' reader, which
    decodes with the schemas the bag carries)."""
    from rosbags.highlevel import AnyReader

    folder = _bag_folder(path)
    if not folder.exists():
        raise PlemError(f"No recording at {path}", what="A rosbag2 folder from plem record",
                        why="The path does not exist", how="Check the path")
    if not (folder / "metadata.yaml").exists():
        raise _not_finalised(folder)
    reader = AnyReader([folder])
    try:
        reader.open()
    except Exception as exc:  # rosbags raises several types for a damaged bag
        raise PlemError(f"Cannot read the recording {folder}", what="A rosbag2 bag (MCAP)",
                        why=str(exc), how="Record again, or check the folder") from None
    custom = {}
    for r in reader.readers:  # rosbag2 metadata's custom_data (version 6 on)
        data = r.storage.metadata.custom
        if isinstance(data, dict):  # metadata.yaml is anyone's text
            custom.update({str(k): str(v) for k, v in data.items()})

    def messages() -> Iterator[BagMessage]:
        try:
            conns = [c for c in reader.connections if topics(c.topic)]
            for conn, t, raw in reader.messages(connections=conns):
                yield BagMessage(conn.topic, conn.msgtype, t, reader.deserialize(raw,
                                                                                conn.msgtype))
        except Exception as exc:  # ReaderError, or a damaged message rosbags cannot decode
            raise PlemError(f"Cannot read the recording {folder}", what="A rosbag2 bag",
                            why=f"{type(exc).__name__}: {exc}", how="Record again") from None
        finally:
            reader.close()
    return custom, messages()


def seconds(t) -> float:
    """builtin_interfaces Time/Duration as float seconds."""
    return t.sec + t.nanosec * 1e-9


# --- recovery ------------------------------------------------------------------------------------
def reindex(folder: Path) -> tuple[Path, dict[str, int], bool]:
    """A killed recording made whole: every complete record of its MCAP file(s), read with
    mcap's stream reader, written to a new bag in the folder's place; the original folder is
    kept as ``<folder>.crashed``. Returns the kept folder, the messages per topic, and whether
    a partial record was dropped at the end."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    folder = _bag_folder(folder)
    if (folder / "metadata.yaml").exists():
        raise PlemError(f"{folder} needs no reindex", what="A recording that was killed",
                        why="It has its metadata.yaml: it was finalised",
                        how=f"Read it as it is (plem plot {folder})", file=str(folder))
    files = sorted(folder.glob("*.mcap")) if folder.is_dir() else []
    if not files:
        raise PlemError(f"No MCAP file in {folder}", what="A folder written by plem record",
                        why="There is nothing to recover", how="Check the path")
    kept = folder.with_name(folder.name + ".crashed")
    work = folder.with_name(f".{folder.name}.reindex-{os.getpid()}")
    if kept.exists():
        raise PlemError(f"{kept} exists", what="Room to keep the original beside the result",
                        why="A previous reindex left it", how=f"Move {kept} away first")
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    out = BagWriter(work / folder.name)
    truncated = False
    try:
        for f in files:
            with f.open("rb") as stream:
                try:
                    for schema, channel, message in NonSeekingReader(stream).iter_messages(
                            log_time_order=False):
                        if schema.name not in out.store.types:
                            raise PlemError(
                                f"{f.name} is not a plem record bag", what="A recording "
                                "written by plem record (its message types)",
                                why=f"topic {channel.topic} has the type {schema.name}, "
                                    "which plem record never writes",
                                how="Recover other MCAP files with the mcap tool "
                                    "(mcap recover)", file=str(f))
                        if "transient_local" in channel.metadata.get(
                                "offered_qos_profiles", ""):
                            out.latched.add(channel.topic)  # as the original offered it
                        out.write_raw(channel.topic, schema.name, message.data,
                                      message.log_time)
                except PlemError:
                    raise
                except (McapError, EOFError, ValueError):
                    truncated = True  # the record the kill cut short; all before it is kept
                except Exception:
                    # damaged bytes make mcap raise more than McapError: zstd's and lz4's
                    # errors, struct.error, OverflowError, a MemoryError for a length that
                    # lies. Everything before the damage is kept, as for a cut record.
                    truncated = True
        out.close()
        os.rename(folder, kept)
        os.rename(work / folder.name, folder)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return kept, out.counts, truncated
