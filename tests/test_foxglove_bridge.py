"""foxglove_bridge_node serves the graph's topics on a Foxglove WebSocket: a client that connects as the
Foxglove app does is told about the server and offered /loopy/pose with its ROS 2 schema, as CDR."""
import base64
import json
import os
import socket
import struct
import time

from loopy_msgs_py import topics
from loopy_msgs_py.conversions.pose import matrix_to_pose_stamped
from test_dds_processes import rclpy_node, start, stop  # noqa: F401  (rclpy_node is a fixture)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def websocket_texts(port: int, want: int, timeout: float = 30.0) -> list[dict]:
    """The first ``want`` JSON text frames a Foxglove WebSocket server sends a new client."""
    sock = socket.create_connection(('127.0.0.1', port), timeout=timeout)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f'GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n'
                  f'Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n'
                  'Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n').encode())
    buf = b''
    while b'\r\n\r\n' not in buf:
        buf += sock.recv(4096)
    head, buf = buf.split(b'\r\n\r\n', 1)
    assert b' 101 ' in head.split(b'\r\n')[0], head

    def take(n):
        nonlocal buf
        while len(buf) < n:
            buf += sock.recv(65536)
        out, buf = buf[:n], buf[n:]
        return out
    texts = []
    while len(texts) < want:
        b0, b1 = take(2)
        n = b1 & 0x7F
        n = struct.unpack('>H', take(2))[0] if n == 126 else struct.unpack('>Q', take(8))[0] if n == 127 else n
        payload = take(n)
        if b0 & 0x0F == 1:                      # a text frame (server frames are not masked)
            texts.append(json.loads(payload))
    sock.close()
    return texts


def test_bridge_offers_the_pose_to_a_foxglove_client(tmp_path, ros_env, rclpy_node):  # noqa: F811
    import numpy as np
    from geometry_msgs.msg import PoseStamped
    pub = rclpy_node.create_publisher(PoseStamped, topics.POSE, topics.bag_qos())
    port = free_port()
    bridge = start('foxglove_bridge_node', '-p', f'port:={port}', env=ros_env, log=tmp_path / 'bridge.log')
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and pub.get_subscription_count() < 1:
        pub.publish(matrix_to_pose_stamped(np.eye(4)))
        time.sleep(0.2)
    assert pub.get_subscription_count() >= 1, (tmp_path / 'bridge.log').read_text()
    texts = websocket_texts(port, 2)
    assert texts[0]['op'] == 'serverInfo', texts
    channels = [c for t in texts if t['op'] == 'advertise' for c in t['channels']]
    (pose,) = [c for c in channels if c['topic'] == topics.POSE]
    assert pose['encoding'] == 'cdr' and pose['schemaName'] == 'geometry_msgs/msg/PoseStamped'
    assert pose['schemaEncoding'] == 'ros2msg' and 'geometry_msgs/Pose pose' in pose['schema']
    stop(bridge)
