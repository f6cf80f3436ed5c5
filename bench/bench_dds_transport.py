"""Whether Loopy's Fast DDS profile (a 64 MiB shared-memory segment) is still needed: large messages between
two processes on one host, under Loopy's profile, Fast DDS's defaults and Fast DDS's LARGE_DATA builtin
transports (``FASTDDS_BUILTIN_TRANSPORTS``), for the graph's two kinds of QoS.

    .venv/bin/python bench/bench_dds_transport.py [--count 40] [--hz 15]

Per configuration, size and QoS it prints the messages delivered of those sent and the median and p95
latency (publish to callback, one clock: both processes are on this host). The sizes are a 320x240 colour
image, a 640x480 colour image, the bundled bag's active-submap model and a larger model. The last
configuration is a camera driver on Fast DDS's defaults publishing to a Loopy process: the writer's
transport decides."""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from loopy_msgs_py.process_env import ros_environment

SIZES = {'qvga rgb8 0.23 MB': 230_400, 'vga rgb8 0.92 MB': 921_600, 'model 1.25 MB': 1_250_000,
         'model 3.2 MB': 3_200_000}
QOS = ('sensor', 'reliable')

PEER = r'''
import json, sys, time
import numpy as np
import rclpy
from sensor_msgs.msg import Image
from loopy_msgs_py import topics
role, qos, size, count, hz = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
rclpy.init()
node = rclpy.create_node('transport_' + role)
profile = topics.sensor_qos(10) if qos == 'sensor' else topics.qos_by_name(qos)
if role == 'sub':
    lat = []
    node.create_subscription(Image, '/transport_probe',
                             lambda m: lat.append(time.time() - m.header.stamp.sec - m.header.stamp.nanosec * 1e-9),
                             profile)
    print('ready', flush=True)
    end = time.monotonic() + 60
    while time.monotonic() < end and len(lat) < count:
        rclpy.spin_once(node, timeout_sec=0.1)
    t_quiet = time.monotonic() + 2.0
    while time.monotonic() < t_quiet and len(lat) < count:
        rclpy.spin_once(node, timeout_sec=0.1)
    print(json.dumps(lat), flush=True)
else:
    pub = node.create_publisher(Image, '/transport_probe', profile)
    msg = Image(height=1, width=size // 3, encoding='rgb8', step=size - size % 3)
    msg.data = np.zeros(msg.step, np.uint8).tobytes()
    t0 = time.monotonic()
    while pub.get_subscription_count() == 0 and time.monotonic() - t0 < 20:
        time.sleep(0.05)
    time.sleep(1.0)
    for i in range(count):
        now = time.time()
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(now), int((now % 1) * 1e9)
        pub.publish(msg)
        time.sleep(1.0 / hz)
    time.sleep(3.0)
'''


def environments(domain: int) -> dict[str, tuple[dict[str, str], dict[str, str]]]:
    """(publisher's, subscriber's) environment per configuration; the last is a camera driver with Fast DDS's
    defaults publishing to a Loopy node."""
    base = {k: v for k, v in os.environ.items()
            if k not in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE', 'FASTDDS_BUILTIN_TRANSPORTS')}
    loopy = ros_environment(domain, base=base)
    default = {k: v for k, v in loopy.items() if k not in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')}
    large = dict(default, FASTDDS_BUILTIN_TRANSPORTS='LARGE_DATA')
    return {'loopy profile': (loopy, loopy), 'Fast DDS defaults': (default, default),
            'LARGE_DATA builtin': (large, large), 'defaults -> loopy': (default, loopy)}


def measure(pub_env: dict[str, str], sub_env: dict[str, str], qos: str, size: int, count: int, hz: float) -> tuple[int, float, float]:
    sub = subprocess.Popen([sys.executable, '-c', PEER, 'sub', qos, str(size), str(count), str(hz)], env=sub_env,
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    sub.stdout.readline()                                  # 'ready'
    pub = subprocess.run([sys.executable, '-c', PEER, 'pub', qos, str(size), str(count), str(hz)], env=pub_env,
                         capture_output=True, text=True, timeout=120)
    if pub.returncode != 0:
        raise RuntimeError(pub.stderr[-2000:])
    lat = sorted(json.loads(sub.communicate(timeout=90)[0].strip().splitlines()[-1]))
    if not lat:
        return 0, float('nan'), float('nan')
    return len(lat), lat[len(lat) // 2] * 1e3, lat[min(len(lat) - 1, int(0.95 * len(lat)))] * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--count', type=int, default=40)
    ap.add_argument('--hz', type=float, default=15.0)
    ap.add_argument('--domain', type=int, default=77)
    ap.add_argument('--config', action='append', help='only this configuration (repeatable)')
    a = ap.parse_args()
    print(f'{a.count} messages at {a.hz:g} Hz per row, publisher and subscriber in two processes')
    print(f'{"configuration":20s} {"QoS":9s} {"message":18s} {"delivered":>10s} {"p50 ms":>8s} {"p95 ms":>8s}')
    for name, (pub_env, sub_env) in environments(a.domain).items():
        if a.config and name not in a.config:
            continue
        for qos in QOS:
            for label, size in SIZES.items():
                t0 = time.monotonic()
                got, p50, p95 = measure(pub_env, sub_env, qos, size, a.count, a.hz)
                print(f'{name:20s} {qos:9s} {label:18s} {got:5d}/{a.count:<4d} {p50:8.1f} {p95:8.1f}'
                      f'   ({time.monotonic() - t0:.0f} s)', flush=True)


if __name__ == '__main__':
    main()
