"""A trajectory goal larger than one request, sent in parts.

Every queryable takes at most ``keys.MAX_REQUEST_BYTES`` (1 MiB): a request is copied out of
Zenoh with the GIL held, and the controller manager's 1 kHz loop stands still meanwhile (a
14 MB goal: 15-56 ms on the robot PC, and the RT driver's watchdog held the arm). A longer
goal (a 10-minute recording is about 15 MB) goes as parts of its points, each its own
request to ``.../goal_part`` under one upload id, then the goal itself with the last points
and ``upload`` set: the controller checks and accepts the whole, as if it came at once.
"""

from __future__ import annotations

import uuid

import msgspec

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m

#: bytes: what a part aims at, below the request cap (its fields and framing take the rest)
PART_BYTES = keys.MAX_REQUEST_BYTES * 3 // 4


def parts(goal: m.FollowJointTrajectoryGoal, part_bytes: int = PART_BYTES
          ) -> tuple[list[m.GoalPart], m.FollowJointTrajectoryGoal]:
    """The parts to send before ``goal`` (none when it fits one request) and the goal to
    send after them."""
    points = goal.points
    size = len(m.encode(goal))
    if size <= part_bytes or len(points) < 2:
        return [], goal
    upload = uuid.uuid4().hex[:16]
    # cut by each point's own size: points differ (a rest of 0.0s beside full-precision
    # motion is a fourth of its bytes), and parts cut at the mean size overran the cap
    # (1.17 MB of 1 MiB: the part was refused, and the goal with it)
    cuts, total = [0], 0
    for k, point in enumerate(points):
        n = len(m.encode(point)) + 1  # and its comma
        if total + n > part_bytes and k > cuts[-1]:
            cuts.append(k)
            total = 0
        total += n
    bounds = list(zip(cuts, cuts[1:]))
    out = [m.GoalPart(upload=upload, index=i, joint_names=list(goal.joint_names),
                      points=points[a:b]) for i, (a, b) in enumerate(bounds)]
    return out, msgspec.structs.replace(goal, points=points[cuts[-1]:], upload=upload)


def request_goal(bus, goal: m.FollowJointTrajectoryGoal, controller: str,
                 timeout: float = 5.0) -> m.GoalReply:
    """Send ``goal`` to ``controller``, in parts when it is larger than one request; the
    reply to the goal, or a refusal naming the part that was refused."""
    before, last = parts(goal)
    for part in before:
        ack = bus.request(keys.FJT_GOAL_PART, part, controller=controller, timeout=timeout)
        if not ack.ok:
            return m.GoalReply(accepted=False, error_code=-1,
                               reason=f"part {part.index} of the goal: {ack.reason}")
    return bus.request(keys.FJT_GOAL, last, controller=controller, timeout=timeout)
