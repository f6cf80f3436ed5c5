"""One reset for the whole graph: ``~/reset`` (std_srvs/Trigger) on any node publishes on loopy/reset, and
every node (that one too) drops its state when the message arrives, so that the tracker's submap ids, the
mapper's submaps and the loop closer's pose graph restart together (a reset of one node alone would leave
the others' submap ids and corrections behind)."""
from __future__ import annotations

from typing import Callable

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from . import topics

# reliable but volatile: a node that starts after a reset must not reset on it
RESET_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)


def offer_graph_reset(node, reset: Callable[[], str]) -> None:
    """``reset()`` drops the node's state and says what it dropped (for the log)."""
    name = topics.relative(topics.RESET)
    pub = node.create_publisher(Header, name, RESET_QOS)

    def on_reset(msg: Header) -> None:
        node.get_logger().info(f'graph reset (asked by {msg.frame_id or "?"}): {reset()}')

    def on_service(request, response):
        pub.publish(Header(stamp=node.get_clock().now().to_msg(), frame_id=node.get_fully_qualified_name()))
        response.success, response.message = True, f'reset sent to the graph on {pub.topic_name}'
        return response
    node.create_subscription(Header, name, on_reset, RESET_QOS)
    node.create_service(Trigger, '~/reset', on_service)
