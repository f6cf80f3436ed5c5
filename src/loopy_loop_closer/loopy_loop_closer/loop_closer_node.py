"""loop_closer_node: place recognition, asynchronous submap registration and robust PGO (paper Sec. 3.2).

Subscribes: colour, depth, camera_info (synchronised) and /loopy/tracked_frames (each frame's pose in its
submap's frame, frame_id submap_<id>; conversions.tracked_frame). Publishes /loopy/corrections
(geometry_msgs/PoseArray, latched: poses[i] is T_map<-submap_i for every submap so far),
/loopy/loop_closures/markers (MarkerArray: accepted loop edges green, rejected red, between the corrected
keyframe positions) and /loopy/loop_closer/status
(diagnostic_msgs/DiagnosticArray: loops_detected, loops_accepted, pgo_runs, ...). Service ~/optimize
(std_srvs/Trigger): waits for the queued registrations and runs the pose graph now, publishing its
corrections, so a user needs no SIGINT for the final graph.

Restartable: completed submaps' surfaces, BoW entries and edges are written to ``state_dir`` as they are
made, and a restarted node loads them (the submap in progress when it was killed is rebuilt from the frames
that arrive after the restart).
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseArray
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import ColorRGBA
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from loopy_msgs_py import topics
from loopy_msgs_py.conversions.pose import corrections_to_pose_array
from loopy_msgs_py.conversions.tracked_frame import msg_to_record
from loopy_msgs_py.corrections import dense_corrections
from loopy_msgs_py.graph_reset import offer_graph_reset
from loopy_msgs_py.node_diagnostics import OK, NodeDiagnostics
from loopy_msgs_py.node_runtime import declare, parameters_dict, run_node, settle_parameters
from loopy_msgs_py.output_files import WriteFailures
from loopy_msgs_py.rgbd_input import RGBDInput
from loopy_msgs_py.slam_config import load_preset

from .session import LoopCloserSession
from .vocabulary import DEFAULT_VOCABULARY, Vocabulary


class LoopCloserNode(Node):
    def __init__(self):
        super().__init__('loop_closer', allow_undeclared_parameters=True,
                         automatically_declare_parameters_from_overrides=True)
        d = lambda name, default: declare(self, name, default)  # noqa: E731
        output_dir = d('output_dir', '')
        state_dir = d('state_dir', str(Path(output_dir) / 'loop_closer') if output_dir else '')
        vocabulary = Vocabulary.load(d('vocabulary', str(DEFAULT_VOCABULARY)))
        self.map_frame = d('map_frame', topics.MAP_FRAME)
        params = parameters_dict(self)
        config = load_preset(str(params.get('preset', 'cpu')), params)
        cfg = config.loop
        self.writes = WriteFailures(lambda text: self.get_logger().error(text))
        self._session_args = (cfg, vocabulary, Path(state_dir) if state_dir else None, self.writes)
        self.session = LoopCloserSession(*self._session_args)
        self.images: dict[int, tuple] = {}
        self.poses: dict[int, tuple[int, np.ndarray, bool]] = {}
        latched = topics.latched_qos()
        self.corr_pub = self.create_publisher(PoseArray, topics.relative(topics.CORRECTIONS), latched)
        self.marker_pub = self.create_publisher(MarkerArray, topics.relative(topics.LOOP_MARKERS), latched)
        self.status_pub = self.create_publisher(DiagnosticArray, topics.relative(topics.LOOP_STATUS), latched)
        self.create_subscription(PointCloud2, topics.relative(topics.TRACKED_FRAMES), self._on_pose,
                                 topics.stream_qos())
        self.input = RGBDInput(self, self._on_frame)
        settle_parameters(self, config)
        NodeDiagnostics(self, 'loop closure', lambda: (OK, 'running', self.session.status()))
        self.create_timer(0.2, self._poll)
        self.create_service(Trigger, '~/optimize', self._srv_optimize)
        offer_graph_reset(self, self._reset)
        restored = len(self.session.submaps)
        self.get_logger().info(f'loop closure: {vocabulary.words}-word vocabulary, top {cfg.top_k}, gap {cfg.min_gap}, '
                               f'prefilter {cfg.prefilter}, l_min {cfg.l_min}'
                               + (f'; restored {restored} submaps from {state_dir}' if restored else ''))
        if restored:
            self._poll()

    def _on_frame(self, stamp_ns, rgb, depth, intr) -> None:
        self.images[stamp_ns] = (rgb, depth, intr)
        self._drain()

    def _on_pose(self, msg: PointCloud2) -> None:
        try:
            rec = msg_to_record(msg)
            link = (rec.link_submap, rec.link_T) if rec.link_T is not None else None
            self.poses[rec.stamp_ns] = (rec.submap_id, rec.T_local, rec.chain_start, link)
        except ValueError as exc:
            self.get_logger().error(f'tracked frame rejected ({msg.header.frame_id!r}): {exc}')
            return
        self._drain()

    def _drain(self) -> None:
        for stamp in sorted(set(self.images) & set(self.poses)):
            rgb, depth, intr = self.images.pop(stamp)
            sid, T, chain_start, link = self.poses.pop(stamp)
            before = self.session.active
            self.session.add_frame(sid, T, rgb, depth, intr, chain_start, link)
            if before is not None and self.session.active != before:
                self.get_logger().info(f'submap {before} complete: {self.session.status()["pending_registrations"]} '
                                       'registrations queued')
        for old in [s for s in self.images if len(self.images) > 60 and s < max(self.images) - 5_000_000_000]:
            del self.images[old]           # frames the tracker never reported (dropped live): forget them

    def _poll(self, wait: bool = False) -> None:
        new = self.session.poll(wait) if not wait else self.session.finish()
        if new is not None:
            self._publish()
        elif wait:
            self._publish_status()

    def _reset(self) -> str:
        """Registrations in flight finish first; the saved state goes too, so a respawn does not bring it back;
        empty corrections replace the latched ones."""
        n = len(self.session.submaps)
        self.session.pool.shutdown(wait=True)
        state_dir = self._session_args[2]
        if state_dir is not None and state_dir.exists():
            shutil.rmtree(state_dir)
        self.session = LoopCloserSession(*self._session_args)
        self.input.restart()
        self.images.clear()
        self.poses.clear()
        identity = {0: np.eye(4)}
        self.corr_pub.publish(corrections_to_pose_array(identity, self.map_frame, self.get_clock().now().to_msg()))
        self._publish_markers(identity)
        self._publish_status()
        return f'{n} submaps and their loop edges dropped'

    def _srv_optimize(self, request, response):
        if self.session.optimize_now() is None:
            response.success, response.message = False, 'no loop closure yet: nothing to optimise'
        else:
            self._publish()
            response.success, response.message = True, json.dumps(self.session.status())
        return response

    def _publish(self) -> None:
        s = self.session
        upto = max(s.submaps) if s.submaps else 0
        corr = dense_corrections(s.corrections, upto)
        self.corr_pub.publish(corrections_to_pose_array(corr, self.map_frame, self.get_clock().now().to_msg()))
        self._publish_markers(corr)
        self._publish_status()
        st = s.status()
        self.get_logger().info(f'PGO run {st["pgo_runs"]}: {st["loops_accepted"]} of {st["loops_registered"]} '
                               f'registered loops accepted ({st["loops_detected"]} detected)')

    def _publish_markers(self, corr: dict[int, np.ndarray]) -> None:
        r = self.session.result
        if r is None:
            return
        arr = MarkerArray()
        for mid, (edges, colour) in enumerate(((r.accepted, (0.1, 0.9, 0.2)), (r.rejected, (0.9, 0.1, 0.1)))):
            m = Marker()
            m.header.frame_id, m.header.stamp = self.map_frame, self.get_clock().now().to_msg()
            m.ns, m.id, m.type, m.action = 'loop_edges', mid, Marker.LINE_LIST, Marker.ADD
            m.scale.x = 0.02
            m.color = ColorRGBA(r=colour[0], g=colour[1], b=colour[2], a=1.0)
            m.pose.orientation.w = 1.0
            for c in edges:
                for sid in (c.source, c.target):
                    p = (corr[sid] @ self.session.submaps[sid].keyframe_T)[:3, 3]
                    m.points.append(Point(x=float(p[0]), y=float(p[1]), z=float(p[2])))
            arr.markers.append(m)
        self.marker_pub.publish(arr)

    def _publish_status(self) -> None:
        st = self.session.status()
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name='loop_closer', message='running',
                                       hardware_id='loopy', values=[KeyValue(key=k, value=str(v)) for k, v in st.items()])]
        self.status_pub.publish(msg)

    def finish(self) -> None:
        """End of capture: the last submap completes and the graph is optimised once more."""
        self._drain()
        self._poll(wait=True)
        for pub in (self.corr_pub, self.marker_pub, self.status_pub):
            pub.wait_for_all_acked(Duration(seconds=5.0))
        self.get_logger().info(f'loop closer finished: {self.session.status()}')


def main(args=None) -> int:
    return run_node(LoopCloserNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
