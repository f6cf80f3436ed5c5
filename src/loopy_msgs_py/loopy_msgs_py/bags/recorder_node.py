"""bag_recorder_node: writes chosen (or all) DDS topics to a rosbag2 bag (mcap by default).

Topics are discovered as they appear; each subscription copies its publishers' QoS (best effort if any
publisher is best effort, transient local if all are) so latched topics are caught and best-effort
streams still match, and the publishers' profiles are stored as rosbag2's offered_qos_profiles, so the
player replays latched topics latched. Messages are stored as received CDR bytes, stamped with receive
time. A topic whose type this process cannot import (a driver's custom message) is skipped with one warning.
"""
from __future__ import annotations

from rclpy.node import Node
from rclpy.qos import QoSProfile

from .. import topics
from ..node_runtime import run_node
from .bag_io import TYPESTORE, BagWriter, get_message, offered_qos

ALWAYS_EXCLUDED = {'/rosout', '/parameter_events'}


class BagRecorder(Node):
    def __init__(self):
        super().__init__('bag_recorder')
        self.declare_parameter('output', '')
        self.declare_parameter('topics', [''])     # empty: every topic
        self.declare_parameter('exclude', [''])
        self.declare_parameter('storage', 'mcap')
        self.declare_parameter('compress', False)
        self.declare_parameter('discovery_period', 0.25)
        p = lambda n: self.get_parameter(n).value  # noqa: E731
        if not p('output'):
            raise ValueError("parameter 'output' is required")
        self.wanted = {t for t in p('topics') if t}
        self.excluded = ALWAYS_EXCLUDED | {t for t in p('exclude') if t}
        self.writer = BagWriter(p('output'), p('storage'), bool(p('compress')))
        self.subs = {}
        self.counts: dict[str, int] = {}
        self._warned: set[str] = set()
        self.create_timer(float(p('discovery_period')), self._discover)
        self._discover()
        self.get_logger().info(f"recording {sorted(self.wanted) or 'all topics'} to {p('output')}")

    def _qos_for(self, topic: str) -> tuple[QoSProfile, tuple] | None:
        """The subscription's QoS and the publishers' offered profiles, or None while it has none."""
        infos = self.get_publishers_info_by_topic(topic)
        if not infos:
            return None
        return topics.matching_qos(infos), tuple(offered_qos(i.qos_profile) for i in infos)

    def _skip(self, topic: str, why: str) -> None:
        if topic not in self._warned:
            self.get_logger().warning(f'{topic}: {why}, skipped')
            self._warned.add(topic)

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs or topic in self.excluded or (self.wanted and topic not in self.wanted):
                continue
            msgtype = types[0]
            if msgtype not in TYPESTORE.fielddefs:
                self._skip(topic, f'type {msgtype} unknown to the bag typestore')
                continue
            try:
                cls = get_message(msgtype)
            except (ImportError, AttributeError, ValueError) as exc:
                self._skip(topic, f'type {msgtype} cannot be imported here ({exc})')
                continue
            qos = self._qos_for(topic)
            if qos is None:
                continue
            self.writer.add_topic(topic, msgtype, qos[1])
            self.counts[topic] = 0
            self.subs[topic] = self.create_subscription(
                cls, topic, lambda data, t=topic, m=msgtype: self._on_msg(t, m, data), qos[0], raw=True)

    def _on_msg(self, topic: str, msgtype: str, data: bytes) -> None:
        self.writer.write_raw(topic, msgtype, data, self.get_clock().now().nanoseconds)
        self.counts[topic] += 1

    def finish(self) -> None:
        path = self.writer.close()
        summary = ', '.join(f'{t}: {n}' for t, n in sorted(self.counts.items()))
        self.get_logger().info(f'wrote {path} ({summary})')


def main(args=None) -> int:
    return run_node(BagRecorder, args)


if __name__ == '__main__':
    raise SystemExit(main())
