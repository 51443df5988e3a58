"""The one reader of recordings, for ``plem plot``, ``plem play`` and the replay policy.

The recording format is the rosbag2 bag ``plem record`` writes (a folder, or its ``.mcap``
file). Two older formats stay readable because the README promises them:

- JSON lines (``.jsonl``): what ``plem record`` wrote before 0.1 (plot and play);
- a joint trajectory written by hand, for the replay policy: CSV (``.csv``: a header row of
  joint names, optionally with a ``time`` column in s; without one, rows are ``1/rate``
  apart) or JSON (``.json``: ``{"joint_names": [...], "points": [{"time_from_start": s,
  "positions": [...]}, ...]}`` or ``{"joint_names": [...], "dt": s, "positions": [...]}``).

A file of another suffix is JSON lines if its first character is ``{``, CSV otherwise.
Every format becomes the same rows (:func:`load_recording`).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Callable

import msgspec
import numpy as np

from plem_runtime.bus import messages as m
from plem_runtime.errors import ConfigError, PlemError
from plem_runtime.recordings.bag_files import is_bag, read_bag, seconds
from plem_runtime.ros2 import topics

#: bytes: the largest recording a caller that reads what others name (the AI server's replay
#: policy) accepts: 10 min of 7 joints at 100 Hz as CSV is about 4 MB, a bag about 1.8 MB a
#: minute. ``/dev/zero`` once took the AI server from 53 MB to 3 GB in 6 s.
MAX_RECORDING_BYTES = 16 * 1024 * 1024
#: Hz: the spacing of a CSV or JSON trajectory's rows that give no times
DEFAULT_RATE = 30.0


def load_recording(path: Path, rate: float = DEFAULT_RATE, max_bytes: int | None = None
                   ) -> dict:
    """A recording as rows: ``joint_states`` (stamp, name, position, velocity, and cycle when
    recorded), ``command`` (stamp, joint_names, desired, error), ``rt`` (rate_hz) and the
    ``header`` (the robot's name, when recorded), and its ``format`` (bag, jsonl, csv or
    json). ``rate``: for trajectories without times;
    ``max_bytes``: refuse a larger recording (and anything but regular files)."""
    if is_bag(path):
        if max_bytes is not None:
            _check_bag_size(path, max_bytes)
        return _load_bag(path)
    suffix = path.suffix.lower()
    if suffix in (".csv", ".json"):
        return _load_trajectory(path, rate, max_bytes)
    if suffix != ".jsonl":
        first = _read_text(path, _trajectory_error(path), max_bytes).lstrip()[:1]
        if first != "{":
            return _load_trajectory(path, rate, max_bytes)
    return _load_jsonl(path, max_bytes)


def joint_trajectory(rec: dict, path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The joint names, the times from the first sample (s) and the positions (one row per
    sample) of a loaded recording; a ConfigError unless the times increase strictly and
    every position is a finite number. A recorded state whose stamp is not after the one
    before is the same state published again, and left out; a trajectory written by hand
    (CSV, JSON) must have increasing times."""
    bad = _trajectory_error(path)
    js = rec["joint_states"]
    if rec["format"] in ("bag", "jsonl"):
        kept = js[:1]
        for r in js[1:]:
            if r["msg"]["stamp"] > kept[-1]["msg"]["stamp"]:
                kept.append(r)
        js = kept
    names = list(js[0]["msg"]["name"])
    try:
        arr = np.array([r["msg"]["position"] for r in js], dtype=float).reshape(
            len(js), len(names))
    except ValueError:
        raise bad("every point needs one position per joint") from None
    stamps = [r["msg"]["stamp"] for r in js]
    t = np.array(stamps, dtype=float) - stamps[0]
    if not np.all(np.isfinite(arr)) or np.any(np.diff(t) <= 0):
        raise bad("times must increase strictly and positions be finite numbers")
    return names, t, arr


# --- reading bounded text ----------------------------------------------------------------------
def _read_text(path: Path, bad: Callable, max_bytes: int | None) -> str:
    """A recording's text: a regular file (never a device, a FIFO or a directory, which
    would block or never end), at most ``max_bytes`` when given, UTF-8."""
    import os
    import stat

    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO must not block the open
    except OSError as exc:
        raise bad(exc.strerror or str(exc)) from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        raise bad("it is not a regular file (a device, a pipe or a directory)")
    with os.fdopen(fd, "rb") as f:
        if max_bytes is not None and info.st_size > max_bytes:
            raise bad(_too_large(info.st_size, max_bytes))
        raw = f.read() if max_bytes is None else f.read(max_bytes + 1)
    if max_bytes is not None and len(raw) > max_bytes:
        raise bad(f"it grew past {max_bytes // 2 ** 20} MiB while it was read")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise bad(f"it is not UTF-8 text (byte {exc.start})") from None


def _too_large(size: int, max_bytes: int) -> str:
    return (f"it is {size / 2 ** 20:.1f} MiB, more than the {max_bytes // 2 ** 20} MiB a "
            "recording may be (resample it: the replay interpolates at its own dt anyway)")


#: The most a bag's metadata.yaml may hold (plem record writes a few KiB)
MAX_METADATA_BYTES = 1024 * 1024


def _check_bag_size(path: Path, max_bytes: int) -> None:
    """A bag whose files are regular files in its own folder, of at most ``max_bytes``
    together: a FIFO would block the reader, a device never end. The files checked are the
    ones the reader opens, those metadata.yaml names (a name with a folder in it, a path
    outside the bag or a symlink is refused), and the MCAP files beside it."""
    import stat

    from plem_runtime.description.yamlio import YamlLoadError, loads

    bad = _trajectory_error(path)
    folder = path.parent if path.suffix == ".mcap" else path
    if not folder.is_dir():
        return  # the reader says what is missing
    meta = folder / "metadata.yaml"
    names = {f.name for f in folder.glob("*.mcap")}
    if meta.exists() or meta.is_symlink():
        names.add(meta.name)
        try:  # the bounded loader: an alias bomb or a deep nest is refused, not expanded
            info = loads(_read_text(meta, bad, MAX_METADATA_BYTES))[0] or {}
            info = info.get("rosbag2_bagfile_information") or {}
            named = [*(info.get("relative_file_paths") or ()),
                     *(f.get("path") for f in info.get("files") or ())]
        except (YamlLoadError, AttributeError, TypeError):
            raise bad("its metadata.yaml is not a rosbag2 metadata file") from None
        if not all(isinstance(n, str) for n in named):
            raise bad("its metadata.yaml names a file by something that is not a string")
        names.update(named)
    size = 0
    for name in sorted(names):
        if Path(name).name != name or name in ("", ".", "..") or "\0" in name:
            raise bad(f"its metadata.yaml names '{name}', not a file of the bag's own folder")
        mode = (folder / name).lstat().st_mode if (folder / name).is_symlink() or \
            (folder / name).exists() else None
        if mode is None:
            continue  # the reader says what is missing
        if not stat.S_ISREG(mode):
            raise bad(f"{name} is not a regular file (a device, a pipe, a directory or a "
                      "symlink)")
        size += (folder / name).stat().st_size
    if size > max_bytes:
        raise bad(_too_large(size, max_bytes))


# --- rosbag2 (plem record) ---------------------------------------------------------------------
#: the catalogue's bag topics that plot and play read
READ = (topics.JOINT_STATES, topics.RT_LOOP_DIAGNOSTICS, topics.CONTROLLER_FEEDBACK)


def _which(name: str) -> topics.TopicSpec | None:
    return next((t for t in READ if t.in_bag(name)), None)


def _load_bag(path: Path) -> dict:
    custom, messages = read_bag(path, lambda name: _which(name) is not None)
    rows: dict[str, list] = {"joint_states": [], "command": [], "rt": []}
    robot = custom.get("plem.robot", "")
    for item in messages:
        expected = _which(item.topic).type
        if item.msgtype != expected:  # rosbags decodes with the bag's own schema
            raise PlemError(f"{path} is not a plem recording", what=f"{item.topic} of the "
                            f"type {expected}, as plem record writes it",
                            why=f"{item.topic} is {item.msgtype}",
                            how="Give a bag that plem record wrote")
        _add_row(rows, item)
    if not rows["joint_states"]:
        raise PlemError(f"{path} holds no joint states", what="A `plem record` bag",
                        why="No /joint_states messages", how="Record again")
    _check_joint_states(path, rows["joint_states"])
    return {"header": {"robot": robot}, "format": "bag", **rows}


def _add_row(rows: dict[str, list], item) -> None:
    msg = item.msg
    if topics.JOINT_STATES.in_bag(item.topic):
        rows["joint_states"].append({"msg": {
            "stamp": seconds(msg.header.stamp), "name": list(msg.name),
            "position": msg.position.tolist(), "velocity": msg.velocity.tolist()}})
    elif topics.RT_LOOP_DIAGNOSTICS.in_bag(item.topic):
        for st in msg.status:
            if st.name == topics.RT_LOOP_STATUS:
                values = {kv.key: kv.value for kv in st.values}
                try:
                    rate = float(values.get("rate_hz", 1000))
                except ValueError:
                    rate = math.nan
                rows["rt"].append({"msg": {"rate_hz": rate if math.isfinite(rate) and
                                           rate > 0 else 1000.0}})
    else:
        rows["command"].append({"msg": {
            "stamp": seconds(msg.header.stamp), "joint_names": list(msg.joint_names),
            "desired": msg.reference.positions.tolist(),
            "error": msg.error.positions.tolist()}})


def _check_joint_states(path: Path, rows: list[dict]) -> None:
    """Every joint state names as many joints as it has positions (and velocities, when it
    has any): the plot and the player index them together."""
    for n, row in enumerate(rows):
        msg = row["msg"]
        names, pos, vel = msg["name"], msg["position"], msg.get("velocity") or []
        if len(pos) != len(names) or vel and len(vel) != len(names):
            raise PlemError(f"{path} is not a plem recording", what="Joint states with one "
                            "position (and velocity) per joint name",
                            why=f"joint state {n} has {len(names)} names, {len(pos)} positions "
                                f"and {len(vel)} velocities",
                            how="Record again with plem record")


# --- JSON lines (plem record before 0.1) -------------------------------------------------------
def _load_jsonl(path: Path, max_bytes: int | None) -> dict:
    """A recording made by ``plem record`` before 0.1 (JSON lines)."""
    rows: dict[str, list] = {"joint_states": [], "command": [], "robot_state": [], "rt": []}

    def unreadable(why: str) -> PlemError:
        return PlemError(f"Cannot read {path}", what="A `plem record` file", why=why,
                         how="Check the path")
    text = _read_text(path, unreadable, max_bytes)
    types = {"joint_states": m.JointState, "command": m.TrajectoryFeedback,
             "robot_state": m.RobotState, "rt": m.LoopStats}  # as `plem record` wrote them
    header = None
    for n, line in enumerate(text.splitlines(), 1):
        try:
            item = json.loads(line)
            kind = item.get("kind") if isinstance(item, dict) else None
            if kind in types:
                msgspec.convert(item.get("msg"), types[kind])  # every field the plot reads
        except (json.JSONDecodeError, msgspec.ValidationError, RecursionError) as exc:
            why = exc.msg if isinstance(exc, json.JSONDecodeError) else \
                "it nests too deeply" if isinstance(exc, RecursionError) else str(exc)
            raise PlemError(f"{path} is not a plem recording", what="JSON lines from "
                            "`plem record`", why=f"line {n}: {why}",
                            how="Record again with plem record", file=str(path), line=n) from None
        if kind == "header":
            header = item
        elif kind in rows:
            rows[kind].append(item)
    if header is None or not rows["joint_states"]:
        raise PlemError(f"{path} holds no joint states", what="A `plem record` file",
                        why="No header or no joint_states lines", how="Record again")
    _check_joint_states(path, rows["joint_states"])
    return {"header": header, "format": "jsonl", **rows}


# --- CSV and JSON trajectories (the replay policy's files) -------------------------------------
def _trajectory_error(path: Path) -> Callable[..., ConfigError]:
    def bad(why: str, line: int | None = None) -> ConfigError:
        return ConfigError(f"Cannot read the recording {path}",
                           what="A rosbag2 bag from plem record, CSV with a header row of "
                                "joint names (and optionally 'time'), or JSON "
                                "{joint_names, points|positions}",
                           why=why, how="Fix the file", file=str(path), line=line)
    return bad


def _load_trajectory(path: Path, rate: float, max_bytes: int | None) -> dict:
    bad = _trajectory_error(path)
    text = _read_text(path, bad, max_bytes)
    if path.suffix.lower() == ".json":
        names, times, rows = _json_points(text, rate, bad)
    else:
        names, times, rows = _csv_rows(text, rate, bad)
    try:
        rows = [[float(v) for v in row] for row in rows]
    except (TypeError, ValueError):
        raise bad("every point needs one position per joint, a number") from None
    if any(len(row) != len(names) for row in rows):
        raise bad("every point needs one position per joint")
    kind = "json" if path.suffix.lower() == ".json" else "csv"
    return {"header": {"robot": ""}, "format": kind, "command": [], "rt": [], "joint_states": [
        {"msg": {"stamp": t, "name": names, "position": row, "velocity": []}}
        for t, row in zip(times, rows)]}


def _json_points(text: str, rate: float, bad) -> tuple[list[str], list[float], list]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise bad(str(exc), exc.lineno) from None
    except RecursionError:
        raise bad("the JSON nests too deeply") from None
    if not isinstance(data, dict) or not isinstance(data.get("joint_names"), list):
        raise bad("no 'joint_names' list")
    names = [str(n) for n in data["joint_names"]]
    try:
        if "points" in data:
            pts = data["points"]
            times = [float(p["time_from_start"]) for p in pts]
            rows = [p["positions"] for p in pts]
        else:
            rows = data.get("positions") or []
            step = float(data.get("dt", 1.0 / rate))
            times = [k * step for k in range(len(rows))]
    except (TypeError, KeyError, ValueError, AttributeError) as exc:
        raise bad(f"points need a number time_from_start and a positions list ({exc})") \
            from None
    if not rows:
        raise bad("no points")
    return names, times, rows


def _csv_rows(text: str, rate: float, bad) -> tuple[list[str], list[float], list]:
    reader = list(csv.reader(line for line in text.splitlines() if line.strip()))
    if len(reader) < 2:
        raise bad("a header row and at least one row are needed")
    header = [h.strip() for h in reader[0]]
    tcol = header.index("time") if "time" in header else None
    names = [h for k, h in enumerate(header) if k != tcol]
    times, rows = [], []
    for n, row in enumerate(reader[1:], 2):
        try:
            vals = [float(x) for x in row]
        except ValueError:
            raise bad(f"line {n} is not all numbers", n) from None
        if len(vals) != len(header):
            raise bad(f"line {n} has {len(vals)} values for {len(header)} columns", n)
        times.append(vals[tcol] if tcol is not None else (n - 2) / rate)
        rows.append([v for k, v in enumerate(vals) if k != tcol])
    return names, times, rows
