"""A node's health on /diagnostics once a second, the topic diagnostic_aggregator, rqt_robot_monitor and
Foxglove read: one DiagnosticStatus named '<node>: <task>' with a level, a message and key/value figures."""
from __future__ import annotations

from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from . import topics

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
# () -> (level, message, values)
StatusFn = Callable[[], tuple[bytes, str, dict]]


def diagnostic_array(name: str, level: bytes, message: str, values: dict, stamp, frame_id: str = '') -> DiagnosticArray:
    """One DiagnosticStatus in an array stamped ``stamp``, its values as strings."""
    msg = DiagnosticArray()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.status = [DiagnosticStatus(level=level, name=name, message=message, hardware_id='loopy',
                                   values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])]
    return msg


class NodeDiagnostics:
    def __init__(self, node, task: str, status: StatusFn, period_s: float = 1.0):
        self.node, self.status = node, status
        self.name = f'{node.get_name()}: {task}'
        self.pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        node.create_timer(period_s, self.publish)

    def publish(self) -> None:
        level, message, values = self.status()
        self.pub.publish(diagnostic_array(self.name, level, message, values, self.node.get_clock().now().to_msg()))
