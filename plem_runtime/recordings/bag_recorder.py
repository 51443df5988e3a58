"""Recording a running robot into a bag: what ``plem record`` does for one bag, and
``plem eval`` for one bag per episode.

It subscribes to the robot's keys and writes them as the ROS2 topics robot_state_publisher,
ros2_control and rcl would publish: the catalogue's topics with a bag name
(:mod:`plem_runtime.ros2.topics`, the README's topic table). Samples are queued by Zenoh's
threads and written by the caller's thread (:meth:`BagRecorder.drain`: decode, convert,
serialise), so a slow disk never holds up a subscriber callback. Log times are the time of
arrival; the messages keep their own header stamps.
"""

from __future__ import annotations

import collections
import time
from pathlib import Path

import msgspec

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.recordings.bag_files import BagWriter

#: samples waiting for the writer; beyond this they are dropped and counted (a disk that
#: stalls for seconds must not grow the recorder without bound)
QUEUE = 200_000
#: bytes waiting for the writer, the same way: camera frames are 150 KB each (224x224 rgb8),
#: so 200,000 of them would be 30 GB
QUEUE_BYTES = 256 << 20


def latched(session, robot: str, topic):
    """What a late subscriber of a latched topic gets: the publisher's queryable's answer."""
    try:
        for reply in session.get(topic.latched.format(robot=robot), timeout=2.0):
            if reply.ok is not None:
                return m.decode(reply.ok.payload.to_bytes(), topic.key.message,
                                topic.key.encoding)
    except (msgspec.DecodeError, msgspec.ValidationError):
        pass
    return None


class BagRecorder:
    """One bag of robot ``robot`` at ``out`` (a new folder), recording from construction:
    the latched topics' latest messages first, then what arrives, written by :meth:`drain`
    until :meth:`stop`; :meth:`close` finalises it (or :meth:`discard` removes it)."""

    def __init__(self, session, robot: str, out: Path) -> None:
        from plem_runtime.ros2 import topics

        self.robot, self.out = robot, out
        self.queue: collections.deque = collections.deque()
        self.dropped = 0
        self.queued_bytes = 0  # approximate (Zenoh's threads add, the writer subtracts)
        self.writer = BagWriter(out, robot=robot, latched=topics.latched_bag_names())
        self.subs = []
        try:
            for s in topics.bag_topics():
                self.subs.append(session.declare_subscriber(s.bag_subscription(robot),
                                                            self._on_sample(s)))
            for t in topics.bag_topics():
                if t.latched is not None and (msg := latched(session, robot, t)) is not None:
                    self.writer.write(t.bag, t.type, t.convert(robot, msg), time.time_ns())
        except BaseException:
            self.stop()
            self.writer.discard()
            raise

    def _on_sample(self, s):
        def on_sample(sample) -> None:
            if len(self.queue) >= QUEUE or self.queued_bytes >= QUEUE_BYTES:
                self.dropped += 1
                return
            payload = sample.payload.to_bytes()
            self.queued_bytes += len(payload)
            self.queue.append((time.time_ns(), s, str(sample.key_expr), payload))
        return on_sample

    @property
    def counts(self) -> dict[str, int]:
        return self.writer.counts

    @property
    def closed(self) -> bool:
        return self.writer.closed

    def drain(self) -> None:
        """Write what the subscribers queued: decode, convert to the ROS2 shape, serialise."""
        from plem_runtime.ros2.conversions import ConversionError

        queue, writer, robot = self.queue, self.writer, self.robot
        while queue:
            t_ns, s, key_expr, payload = queue.popleft()
            self.queued_bytes = max(0, self.queued_bytes - len(payload))
            try:
                msg = m.decode(payload, s.key.message, s.key.encoding)
                value = s.convert(robot, msg)
            except (msgspec.DecodeError, msgspec.ValidationError):
                continue  # not the runtime's bytes: skipped, as every reader does
            except ConversionError:
                continue  # no ROS2 shape (a sensor reading that is no image): not recorded
            name = s.bag.format(**(keys.fields(s.key, key_expr) or {}))
            writer.write(name, s.type, value, t_ns)

    def stop(self) -> None:
        """No more samples (those queued are still written by the next drain)."""
        for sub in self.subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        self.subs = []

    def close(self) -> None:
        """Stop, write what is queued and finalise the bag."""
        self.stop()
        self.drain()
        self.writer.close()

    def discard(self) -> None:
        self.stop()
        self.writer.discard()
