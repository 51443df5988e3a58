"""The parts of goals being uploaded to a controller (``bus.goal_parts`` sends them): kept as
arrays until their goal comes, bounded in number, points and age."""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from plem_runtime.bus import messages as m
from plem_runtime.control.trajectory import (
    INVALID_GOAL, PointArrays, TrajectoryError, point_arrays)

#: uploads open at once per controller: a new one drops the oldest
MAX_UPLOADS = 2
#: points of one goal, all its parts together (a 10-minute recording at 50 Hz is 30,000;
#: 100,000 points of 7 joints with velocities and accelerations are 17 MB of arrays)
MAX_GOAL_POINTS = 100_000
#: parts of one goal: joining them is one numpy call per field, which holds the GIL for as
#: long as it takes (100,000 parts of a point each: 55 ms, more than the RT driver's
#: watchdog), and each part is a few objects. goal_parts cuts parts of 0.75 MiB: 256 of them
#: are 192 MB of JSON, more than 100,000 points of 20 joints
MAX_PARTS = 256
#: s an upload may stay open without a next part
UPLOAD_TTL = 30.0
#: characters of an upload id
MAX_UPLOAD_ID = 64


@dataclass
class _Upload:
    joint_names: list[str]
    parts: list[PointArrays] = field(default_factory=list)
    points: int = 0
    touched: float = field(default_factory=time.monotonic)


class Uploads:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._open: collections.OrderedDict[str, _Upload] = collections.OrderedDict()

    def add(self, part: m.GoalPart) -> m.Ack:
        """Keep ``part``; an Ack that says why not."""
        if not part.upload or len(part.upload) > MAX_UPLOAD_ID:
            return m.Ack(ok=False, reason=f"the upload id must be 1 to {MAX_UPLOAD_ID} "
                                          "characters")
        try:
            arrays = point_arrays(part.points, len(part.joint_names))
        except TrajectoryError as exc:
            self.drop(part.upload)
            return m.Ack(ok=False, reason=str(exc))
        with self._lock:
            self._expire()
            upload = self._open.get(part.upload)
            if part.index == 0 and upload is not None:
                # a second part 0 replaced the upload, and the parts after it were added to
                # another's points: the goal that came was not the one its sender sent
                return m.Ack(ok=False, reason="an upload with this id is open already: "
                                              "each goal sent in parts takes a new id")
            if part.index == 0:
                upload = self._open[part.upload] = _Upload(list(part.joint_names))
                self._open.move_to_end(part.upload)
                while len(self._open) > MAX_UPLOADS:
                    self._open.popitem(last=False)
            problem = _problem(upload, part, len(arrays))
            if problem:
                self._open.pop(part.upload, None)
                return m.Ack(ok=False, reason=problem)
            upload.parts.append(arrays)
            upload.points += len(arrays)
            upload.touched = time.monotonic()
        return m.Ack(ok=True)

    def take(self, upload: str, joint_names: list[str]) -> list[PointArrays]:
        """The parts of ``upload`` (and it is closed); raises TrajectoryError why not."""
        with self._lock:
            self._expire()
            found = self._open.pop(upload, None)
        if found is None:
            raise TrajectoryError(f"upload '{upload[:MAX_UPLOAD_ID]}': no such upload is "
                                  "open (its parts never came, or it expired or was "
                                  "dropped)", INVALID_GOAL)
        if list(joint_names) != found.joint_names:
            raise TrajectoryError(f"upload '{upload}': the goal's joint_names differ from its "
                                  "parts'", INVALID_GOAL)
        return found.parts

    def drop(self, upload: str) -> None:
        with self._lock:
            self._open.pop(upload, None)

    def _expire(self) -> None:
        now = time.monotonic()
        for key in [k for k, u in self._open.items() if now - u.touched > UPLOAD_TTL]:
            del self._open[key]


def _problem(upload: _Upload | None, part: m.GoalPart, points: int) -> str | None:
    """Why ``part`` (of ``points`` points) cannot be the next part of ``upload``, or None."""
    if upload is None:
        return "no upload with this id is open (its part 0 never came, or it expired or " \
               "was dropped)"
    if part.index != len(upload.parts):
        return f"part {part.index} came after {len(upload.parts)} parts"
    if list(part.joint_names) != upload.joint_names:
        return "its joint_names differ from part 0's"
    if part.index >= MAX_PARTS:
        return f"the goal would have more than {MAX_PARTS} parts (send fewer, larger ones)"
    if upload.points + points > MAX_GOAL_POINTS:
        return f"the goal would have more than {MAX_GOAL_POINTS} points"
    return None


def joined(parts: list[PointArrays]) -> PointArrays:
    """The parts as one set of arrays; they must give the same fields."""
    if len(parts) == 1:
        return parts[0]
    kinds = {(p.velocities is not None, p.accelerations is not None) for p in parts}
    if len(kinds) > 1:
        raise TrajectoryError("points mix positions-only, velocities and accelerations",
                              INVALID_GOAL)
    has_v, has_a = kinds.pop()
    return PointArrays(np.concatenate([p.times for p in parts]),
                       np.concatenate([p.positions for p in parts]),
                       np.concatenate([p.velocities for p in parts]) if has_v else None,
                       np.concatenate([p.accelerations for p in parts]) if has_a else None)
