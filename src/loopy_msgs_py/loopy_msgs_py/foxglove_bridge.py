"""foxglove_bridge_node: the graph's live output on a Foxglove WebSocket server (foxglove-sdk), for a user
without RViz: pose, odometry, path, map and submap clouds, mesh, loop markers, TF and the colour image.

Messages are forwarded as the CDR bytes they arrived in, on channels whose schema is the ROS 2 message
definition (encoding ``ros2msg``), which Foxglove decodes itself, so nothing is converted or unpickled.
Topics are discovered as they appear; each subscription matches its publishers' QoS.
"""
from __future__ import annotations

from rclpy.node import Node

from . import topics
from .bags.bag_io import TYPESTORE
from .node_runtime import run_node

DEFAULT_TOPICS = [topics.POSE, topics.ODOMETRY, topics.PATH, topics.MAP_CLOUD, topics.SUBMAP_CLOUDS, topics.MESH,
                  topics.LOOP_MARKERS, topics.LOOP_STATUS, '/tf', '/tf_static', topics.COLOR_IMAGE,
                  topics.DIAGNOSTICS]


class FoxgloveBridge(Node):
    def __init__(self):
        super().__init__('foxglove_bridge')
        import foxglove
        self.declare_parameter('host', '127.0.0.1')     # 0.0.0.0 to be seen from other machines
        self.declare_parameter('port', 8765)
        self.declare_parameter('topics', DEFAULT_TOPICS)
        p = lambda n: self.get_parameter(n).value  # noqa: E731
        self.wanted = {self.resolve_topic_name(t) for t in p('topics') if t}
        self.server = foxglove.start_server(name='loopy', host=p('host'), port=int(p('port')))
        self.channels: dict[str, object] = {}
        self.subs = {}
        self.create_timer(0.5, self._discover)
        self.get_logger().info(f'Foxglove WebSocket on ws://{p("host")}:{self.server.port}: {sorted(self.wanted)}')

    def _discover(self) -> None:
        import foxglove
        from .bags.bag_io import get_message
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs or topic not in self.wanted:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            msgtype = types[0]
            try:
                cls = get_message(msgtype)
                definition = TYPESTORE.generate_msgdef(msgtype, ros_version=2)[0]
            except (ImportError, AttributeError, ValueError, KeyError) as exc:
                self.get_logger().warning(f'{topic}: type {msgtype} not bridged ({exc})')
                self.subs[topic] = None
                continue
            channel = foxglove.Channel(topic, message_encoding='cdr', schema=foxglove.Schema(
                name=msgtype, encoding='ros2msg', data=definition.encode()))
            self.channels[topic] = channel
            self.subs[topic] = self.create_subscription(
                cls, topic, lambda data, c=channel: c.log(data, log_time=self.get_clock().now().nanoseconds),
                topics.matching_qos(infos), raw=True)

    def finish(self) -> None:
        self.server.stop()


def main(args=None) -> int:
    return run_node(FoxgloveBridge, args)


if __name__ == '__main__':
    raise SystemExit(main())
