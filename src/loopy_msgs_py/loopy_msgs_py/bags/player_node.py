"""bag_player_node: replays a bag onto DDS (rate, /clock, offset, duration, lockstep).

Messages go out as the stored CDR bytes, topics recorded as latched (transient local offered QoS) are
offered latched again; image_transport-style compressed image topics are decoded and
published raw on their base topic (``.../image_raw``), as a camera driver would. The bag streams from disk
one frame at a time (a first pass reads only its stamps), so memory does not grow with its length. In lockstep mode a
frame (all messages sharing one bag time) is published only after ``ack_topic`` has acknowledged the
previous frame's stamp, so regression runs are deterministic whatever the CPU speed.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Iterator

from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage
from std_msgs.msg import Header

from .. import topics
from ..conversions import ConversionError
from ..conversions.pose import ns_to_stamp, stamp_to_ns
from ..node_runtime import run_node
from .bag_io import (IMAGE_TYPES, bag_topics, decompressed, get_message, header_stamp_ns, iter_bag,
                     latched_topics)


class BagPlayer(Node):
    def __init__(self):
        super().__init__('bag_player')
        self.declare_parameter('bag', '')
        self.declare_parameter('rate', 1.0)            # 0: as fast as possible
        self.declare_parameter('start_offset', 0.0)    # seconds from the bag start
        self.declare_parameter('duration', 0.0)        # seconds; 0: to the end
        self.declare_parameter('publish_clock', True)
        self.declare_parameter('lockstep', False)
        self.declare_parameter('ack_topic', topics.relative(topics.PLAYER_ACK))
        self.declare_parameter('ack_timeout', 120.0)   # seconds before a missing ack is logged and skipped
        self.declare_parameter('decompress', True)
        self.declare_parameter('wait_for', [''])          # 'topic=N': start once topic has N readers
        self.declare_parameter('settle', 1.0)              # seconds after wait_for before the first frame
        self.declare_parameter('progress_every', 0)        # log progress every N frames (0: never)
        self.declare_parameter('summary_path', '')         # JSON summary written at the end
        self.declare_parameter('topics', [''])
        self.declare_parameter('qos', 'reliable')
        p = lambda n: self.get_parameter(n).value  # noqa: E731
        bag = p('bag')
        if not bag:
            raise ValueError("parameter 'bag' is required")
        self.rate, self.lockstep = float(p('rate')), bool(p('lockstep'))
        if self.rate < 0:
            raise ValueError(f'rate must be >= 0, got {self.rate}')
        self.ack_timeout = float(p('ack_timeout'))
        self.decompress = bool(p('decompress'))
        wanted = {t for t in p('topics') if t} or None
        qos = topics.qos_by_name(p('qos'))
        self.bag, self.wanted = bag, wanted
        self.span, self.n_frames = self._scan(float(p('start_offset')), float(p('duration')))
        self.publishers_ = {}
        latched = latched_topics(bag)          # recorded as transient local: offered so again
        for topic, (msgtype, _) in bag_topics(bag).items():
            if wanted is None or topic in wanted:
                out_topic, out_type = self._replayed_as(topic, msgtype)
                # relative: a player started in a namespace (-r __ns:=/robot1) replays into it
                self.publishers_[out_topic] = self.create_publisher(get_message(out_type), topics.relative(out_topic),
                                                                    latched.get(out_topic, qos))
        self.clock_pub = self.create_publisher(Clock, topics.CLOCK, 10) if p('publish_clock') else None
        self.acked: set[int] = set()
        self.frame_stamps: dict[int, int] = {}     # bag time -> its image's header stamp
        if self.lockstep:
            self.ack_sub = self.create_subscription(Header, p('ack_topic'), self._on_ack, topics.stream_qos())
        self.wait_for = [(t.rsplit('=', 1)[0], int(t.rsplit('=', 1)[1])) for t in p('wait_for') if t]
        self.settle = float(p('settle'))
        self.progress_every, self.summary_path = int(p('progress_every')), p('summary_path')
        self.wall_start = None
        self.published_frames = 0
        self.published_at: list[tuple[int, float]] = []   # (image stamp ns, wall time its images went out)
        self.done = False
        self.get_logger().info(f'{bag}: {self.n_frames} frames on {len(self.publishers_)} topics, '
                               f'rate {self.rate or "max"}, lockstep {self.lockstep}')

    def _scan(self, offset: float, duration: float) -> tuple[tuple[int, int], int]:
        """The replayed stamp range and its number of frames, from the stamps alone."""
        stamps = sorted({m.stamp_ns for m in iter_bag(self.bag, self.wanted)})
        if not stamps:
            return (0, -1), 0
        t0 = stamps[0] + int(offset * 1e9)
        t1 = t0 + int(duration * 1e9) if duration > 0 else stamps[-1]
        return (t0, t1), sum(1 for s in stamps if t0 <= s <= t1)

    def _replayed_as(self, topic: str, msgtype: str) -> tuple[str, str]:
        if self.decompress and msgtype == 'sensor_msgs/msg/CompressedImage':
            for suffix in topics.COMPRESSED_SUFFIX.values():
                if topic.endswith(suffix):
                    return topic[:-len(suffix)], 'sensor_msgs/msg/Image'
        return topic, msgtype

    def _frames(self) -> Iterator[tuple[int, list]]:
        """(stamp, [(topic, CDR bytes)]) per bag time in the range, read and decoded as replayed."""
        t0, t1 = self.span
        stamp, msgs = None, []
        for m in iter_bag(self.bag, self.wanted):
            if not t0 <= m.stamp_ns <= t1:
                continue
            if m.stamp_ns != stamp and msgs:
                yield stamp, msgs
                msgs = []
            stamp = m.stamp_ns
            out_topic, out_type = self._replayed_as(m.topic, m.msgtype)
            data = m.data
            if out_type != m.msgtype:
                try:
                    data = serialize_message(decompressed(deserialize_message(m.data, CompressedImage)))
                except ConversionError as exc:       # a corrupt payload is the graph's input fault to meet
                    self.get_logger().error(f'{m.topic} at bag time {m.stamp_ns}: {exc}; not replayed '
                                            '(decompress:=false replays it as recorded)')
                    continue
            if m.msgtype in IMAGE_TYPES and stamp not in self.frame_stamps:
                self.frame_stamps[stamp] = header_stamp_ns(m.data) or stamp
            msgs.append((out_topic, data))
        if msgs:
            yield stamp, msgs

    def _on_ack(self, msg: Header):
        self.acked.add(stamp_to_ns(msg.stamp))

    def _subscribers_ready(self) -> bool:
        """Our own publishers count matched readers (writer-side match: nothing sent after it is lost);
        other topics go by the graph."""
        def count(topic: str) -> int:
            pub = self.publishers_.get(topic) or (self.clock_pub if topic == topics.CLOCK else None)
            return pub.get_subscription_count() if pub is not None else self.count_subscribers(topic)
        return all(count(t) >= n for t, n in self.wait_for)

    def _image_readers(self) -> dict[bytes, tuple[tuple[str, str], str]]:
        """Lockstep: the readers of the replayed topics (endpoint gid -> ((node name, namespace), topic)), from
        the graph."""
        if not self.lockstep:
            return {}
        return {bytes(i.endpoint_gid): ((i.node_name, i.node_namespace), pub.topic_name)
                for pub in self.publishers_.values() for i in self.get_subscriptions_info_by_topic(pub.topic_name)}

    def _await_ack(self, stamp: int, sent: tuple, spin_once) -> None:
        """Lockstep: wait for the ack of ``stamp``. A tracker that restarted meanwhile (a new reader on the node
        that acks, on a topic where it had one when the frame went out) never got the frame: it goes out again
        once that reader is up (the readers that had it drop the repeat). A reader of a topic the node had none
        on is discovery finishing late, not a restart (it made a lockstep run send its first frame twice)."""
        msgs, readers = sent
        deadline = time.monotonic() + self.ack_timeout
        checked = time.monotonic()
        while stamp not in self.acked and time.monotonic() < deadline:
            spin_once(0.1)                  # returns when the ack's callback has run
            if time.monotonic() - checked < 0.5:
                continue
            checked = time.monotonic()
            ackers = {(i.node_name, i.node_namespace) for i in self.get_publishers_info_by_topic(self.ack_sub.topic_name)}
            now = self._image_readers()
            had = set(readers.values())
            if any(gid not in readers and node in ackers and (node, topic) in had
                   for gid, (node, topic) in now.items()):
                spin_for(1.0, spin_once)             # its subscription is in the graph: let the writers match it
                self.get_logger().warning(f'the acknowledging node restarted: frame {stamp} sent again')
                for out_topic, data in msgs:
                    self.publishers_[out_topic].publish(data)
                deadline = time.monotonic() + self.ack_timeout
                readers = now
        if stamp not in self.acked:
            self.get_logger().warning(f'no ack for stamp {stamp} within {self.ack_timeout} s')

    def run(self, spin_once) -> None:
        """Publish every frame; ``spin_once`` services callbacks (acks) while waiting."""
        while self.wait_for and not self._subscribers_ready():
            spin_once(0.1)
        # a writer's match is one side of it: the reader matches the writer on its own announcement, and a frame
        # that reaches it before then is dropped (Fast DDS #2641; CI lost a namespaced tracker's frame 0)
        if self.wait_for:
            spin_for(self.settle, spin_once)
        self.get_logger().info('readers ready: publishing')
        self.wall_start = time.monotonic()
        wall0, bag0 = None, None           # the replay clock starts at the first frame read
        prev_stamp, prev_msgs = None, ([], {})
        for stamp, msgs in self._frames():
            if bag0 is None:
                wall0, bag0 = time.monotonic(), stamp
            if self.lockstep and prev_stamp is not None:
                self._await_ack(prev_stamp, prev_msgs, spin_once)
            elif self.rate > 0:
                target = wall0 + (stamp - bag0) * 1e-9 / self.rate
                while (delay := target - time.monotonic()) > 0:
                    spin_once(min(delay, 0.05))
            if self.clock_pub is not None:
                self.clock_pub.publish(Clock(clock=ns_to_stamp(stamp)))
            readers = self._image_readers()
            prev_stamp, prev_msgs = self.frame_stamps.pop(stamp, stamp), (msgs, readers)
            self.published_at.append((prev_stamp, time.time()))
            for out_topic, data in msgs:
                self.publishers_[out_topic].publish(data)
            self.published_frames += 1
            if self.progress_every and self.published_frames % self.progress_every == 0:
                self.get_logger().info(f'frame {self.published_frames}/{self.n_frames}')
            spin_once(0.0)
        if self.lockstep and prev_stamp is not None:
            self._await_ack(prev_stamp, prev_msgs, spin_once)
        self.get_logger().info(f'finished: {self.published_frames} frames published')
        self.done = True

    def finish(self) -> None:
        """Also on Ctrl-C: the summary says how far the replay got."""
        if self.summary_path:
            summary = {'frames_published': self.published_frames, 'frames_in_bag_range': self.n_frames,
                       'completed': self.done,
                       'wall_s': time.monotonic() - self.wall_start if self.wall_start else 0.0,
                       'published_at': self.published_at}
            Path(self.summary_path).write_text(json.dumps(summary, indent=2) + '\n')


def spin_for(seconds: float, spin_once) -> None:
    """Service callbacks for ``seconds`` (discovery finishing on the other side of a match)."""
    until = time.monotonic() + seconds
    while time.monotonic() < until:
        spin_once(0.05)


def main(args=None) -> int:
    return run_node(BagPlayer, args)


if __name__ == '__main__':
    raise SystemExit(main())
