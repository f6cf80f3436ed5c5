"""tracker_node: frame-to-model tracking of each RGB-D frame against the active submap it last received.

Subscribes: colour, depth, camera_info (synchronised; see loopy_msgs_py.rgbd_input), the active submap model
(/loopy/active_submap/model + /decoders, latched). Publishes /loopy/pose (the camera's PoseStamped in map, the
image stamp), /loopy/odometry (REP-105: the base in odom, continuous through loop closures), /loopy/path,
/loopy/keyframes (PoseStamped per global keyframe, frame_id submap_<id>), the TF tree of loopy_msgs_py.frames
on /tf and /tf_static and, for the mapper and loop closer, /loopy/tracked_frames (every frame's pose in its
submap's frame, frame_id submap_<id>, with the mapping schedule's decision for it, which the mapper follows:
one record says where the frame is, which submap it belongs to and whether it is mapped; see
loopy_msgs_py.conversions.tracked_frame).

Live mode never waits for the mapper: it keeps the newest frame only (counting the ones it drops) and tracks
against the last model. In lockstep (bag regression) it tracks every frame in order, waits for the model of
the last mapped frame, and acknowledges each frame on ``ack_topic`` so the player sends the next one.
"""
from __future__ import annotations

import json
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path as PathMsg
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32MultiArray, Header

from loopy_msgs_py import topics
from loopy_mapper.torch_device import default_device, resolve_device
from loopy_msgs_py.conversions import ConversionError
from loopy_msgs_py.conversions.model import msg_to_cloud_state, multiarray_to_tensors
from loopy_msgs_py.conversions.pose import (matrices_to_path, matrix_to_odometry, matrix_to_pose_stamped,
                                           matrix_to_transform, ns_to_stamp, odometry_to_matrix,
                                           pose_array_to_corrections, pose_to_matrix, stamp_to_ns)
from loopy_msgs_py.conversions.tracked_frame import TrackedFrameRecord, record_to_msg
from loopy_msgs_py.evaluation.trajectory_metrics import write_tum_trajectory
from loopy_msgs_py.frames import (DEFAULT_BASE_TO_CAMERA, base_pose, camera_start_pose, extrinsic, twist,
                                  world_covariance_to_base)
from loopy_msgs_py.graph_reset import offer_graph_reset
from loopy_msgs_py.node_diagnostics import ERROR, OK, WARN, NodeDiagnostics, diagnostic_array
from loopy_msgs_py.node_runtime import declare, parameters_dict, run_node, settle_parameters
from loopy_msgs_py.output_files import WriteFailures, write_text
from loopy_msgs_py.rgbd_input import RGBDInput
from loopy_msgs_py.slam_config import load_preset

from .checkpoint import TrackerCheckpoint
from .external_odometry import ExternalOdometry
from .motion_prior import ModelAlignment
from .session import TrackingSession


LIVE_DRAIN_CALLBACKS = 16     # callbacks serviced before a live frame is tracked: 5 colour + 5 depth and the rest


class TrackerNode(Node):
    def __init__(self):
        super().__init__('tracker', allow_undeclared_parameters=True,
                         automatically_declare_parameters_from_overrides=True)
        d = lambda name, default: declare(self, name, default)  # noqa: E731
        self.device, device_error = resolve_device(str(d('device', default_device())))
        if device_error:
            self.get_logger().error(device_error)
        torch.set_num_threads(max(int(d('threads', 1)), 1))
        self.output_dir = d('output_dir', '')
        self.lockstep = bool(d('lockstep', False))
        self.model_wait = float(d('model_timeout', 300.0))
        self.path_period = float(d('path_period', 1.0))
        self.path_sent = -float('inf')
        self.map_frame = d('map_frame', topics.MAP_FRAME)
        self.odom_frame = d('odom_frame', topics.ODOM_FRAME)
        self.base_frame = d('base_frame', topics.BASE_FRAME)
        self.camera_frame = d('camera_frame', '')           # '' = the colour image's header.frame_id
        self.T_base_cam = extrinsic(d('base_to_camera', list(DEFAULT_BASE_TO_CAMERA)))
        self.tf_pubs = self._tf_publishers() if d('publish_tf', True) else None
        params = parameters_dict(self)
        cfg = load_preset(str(params.get('preset', 'cpu')), params)
        cfg.device = self.device
        self.cfg = cfg
        # lockstep: frame j is tracked against a model that includes every frame mapped before j - lag
        self.model_lag = cfg.tracking.lockstep_model_lag
        self.session = self._new_session(camera_start_pose(self.T_base_cam))
        checkpoint_dir = d('checkpoint_dir', str(Path(self.output_dir) / 'tracker' / 'checkpoint')
                           if self.output_dir else '')
        keep = ModelAlignment.REBUILD_FRAMES if cfg.tracking.odometry_method == 'model' else 1
        self.checkpoint = TrackerCheckpoint(Path(checkpoint_dir), keep) if checkpoint_dir else None
        self.writes = WriteFailures(lambda text: self.get_logger().error(text))
        self.restored_stamps: set[int] = set()   # frames of the checkpoint: a replay sending them again is acked
        # lockstep, after a restart of the mapper or of this tracker: no model is awaited until one comes for a
        # frame tracked after ``resync_after`` (proof that the mapper hears this tracker), then none for the
        # frames tracked until then (``waive_until``: the mapper may have missed them); the newest held stands in
        self.resync_after: int | None = None
        self.waive_until = -1
        self.mapper_gids: frozenset | None = None
        self._mapper_checked = 0.0
        self.last_base: tuple[int, object] | None = None    # (stamp_ns, T_odom<-base) of the last frame
        # T_odom<-local: odom stays continuous through a relocalization's jump, which map -> odom takes
        self.odom_offset = np.eye(4)
        self.queue: deque = deque()
        self.dropped = 0
        self.dropped_since_tracked = False
        self.missed_at_track = 0      # frames the input never delivered (RGBDInput.missed), at the last track
        self.pending_cloud: dict[int, tuple[str, dict]] = {}
        self.pending_decoders: dict[int, dict] = {}
        self.models: dict = {}               # stamp -> Model, the newest few (lockstep picks one exactly)
        latched = topics.latched_qos()
        self.pose_pub = self.create_publisher(PoseStamped, topics.relative(topics.POSE), topics.bag_qos())
        self.odom_pub = self.create_publisher(Odometry, topics.relative(topics.ODOMETRY), 10)
        self.path_pub = self.create_publisher(PathMsg, topics.relative(topics.PATH), latched)
        self.kf_pub = self.create_publisher(PoseStamped, topics.relative(topics.KEYFRAMES), topics.stream_qos())
        self.status_pub = self.create_publisher(DiagnosticArray, topics.relative(topics.TRACKING_STATUS), 10)
        self.local_pub = self.create_publisher(PointCloud2, topics.relative(topics.TRACKED_FRAMES), topics.stream_qos())
        self.ack_pub = self.create_publisher(Header, d('ack_topic', topics.relative(topics.PLAYER_ACK)),
                                             topics.stream_qos())
        self.model_sub = self.create_subscription(PointCloud2, topics.relative(topics.ACTIVE_SUBMAP_MODEL),
                                                  self._on_model_cloud, latched)
        self.create_subscription(Float32MultiArray, topics.relative(topics.ACTIVE_SUBMAP_DECODERS),
                                 self._on_decoders, latched)
        self.create_subscription(PoseArray, topics.relative(topics.CORRECTIONS), self._on_corrections, latched)
        self.acked_early: set[int] = set()   # lockstep: stamps acknowledged when the input held them
        self.input = RGBDInput(self, self._on_frame, on_skip=self._on_skipped_frame)
        odom_topic = d('odom_topic', '')
        max_gap = float(d('odom_max_gap_s', 0.2))
        self.external = ExternalOdometry(self.T_base_cam, max_gap) if odom_topic else None
        if odom_topic:
            self.create_subscription(Odometry, odom_topic, self._on_external_odometry, topics.sensor_qos(50))
        pose_topic = d('initial_pose_topic', '')
        if pose_topic:
            self.create_subscription(PoseWithCovarianceStamped, pose_topic, self._on_initial_pose, topics.latched_qos())
        offer_graph_reset(self, self._reset)
        settle_parameters(self, cfg, {'publish_tf': self._set_publish_tf,
                                                   'odom_max_gap_s': self._set_odom_max_gap})
        self.diagnostics = NodeDiagnostics(self, 'tracking', self._health)
        self.t_track = 0.0
        self.posed_at: list[tuple[int, float]] = []   # (image stamp ns, wall time its pose went out): latency
        self.get_logger().info(f'tracking on {self.device}, preset {cfg.preset}, init {cfg.tracking.init}, '
                               f'{cfg.tracking.iters} iterations x {cfg.tracking.pixels} pixels, '
                               f'{"lockstep" if self.lockstep else "live"}')
        if self.checkpoint is not None and self.checkpoint.exists():
            self._resume()

    def _new_session(self, start_pose: np.ndarray) -> TrackingSession:
        """A session whose motion prior has made, before any frame comes, what its first frame would wait for."""
        session = TrackingSession(self.cfg, start_pose)
        session.prior.prepare()
        return session

    def _resume(self) -> None:
        """A restarted tracker: the trajectory, schedule and motion prior of its checkpoint."""
        try:
            frames, recent = self.checkpoint.load()
            self.session.resume(frames, recent, self.checkpoint.load_keyframes())
        except (OSError, ValueError, KeyError) as exc:
            self.get_logger().error(f'checkpoint in {self.checkpoint.root} not readable ({exc!r}): starting empty')
            self.session = self._new_session(self.session.start_pose)
            return
        if frames:
            self.restored_stamps = {f.stamp_ns for f in frames}
            self.resync_after = frames[-1].stamp_ns
        self.get_logger().info(f'resumed from the checkpoint in {self.checkpoint.root}: {len(frames)} frames, '
                               f'submap {self.session.submap_id}, motion prior rebuilt from {len(recent)} frames, '
                               f'{len(self.session.keyframes.keyframes)} relocalization keyframes')

    def _watch_mapper(self) -> None:
        """Lockstep: when the mapper is gone, or a new one appeared (a restart: a killed process stays in
        discovery until its lease ends), the models owed for the frames tracked so far may not come."""
        now = time.monotonic()
        if now - self._mapper_checked < 0.2:
            return
        self._mapper_checked = now
        gids = frozenset(bytes(i.endpoint_gid) for i in self.get_publishers_info_by_topic(self.model_sub.topic_name))
        before, self.mapper_gids = self.mapper_gids, gids
        if not before or not self.session.frames or not (gids - before or not gids):
            return                      # the first mapper seen is no restart
        self.resync_after = self.session.frames[-1].stamp_ns
        self.get_logger().warning(f'{"a new mapper appeared" if gids - before else "the mapper is gone"}: no model '
                                  'is awaited until it maps a frame tracked from now on')

    # --- input -------------------------------------------------------------------------------------------
    def _on_external_odometry(self, msg: Odometry) -> None:
        try:
            T = odometry_to_matrix(msg)
        except ConversionError as exc:
            self.get_logger().error(f'external odometry rejected: {exc}')
            return
        if not self.external.add(stamp_to_ns(msg.header.stamp), T):
            self.get_logger().warning('external odometry not newer than its last sample: ignored',
                                      throttle_duration_sec=10.0)

    def _on_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        """The base's start pose in map; only before the first frame (the map is anchored by then)."""
        if self.session.frames:
            self.get_logger().warning('initial pose after the first frame: ignored (the map is anchored)')
            return
        try:
            T_map_base = pose_to_matrix(msg.pose.pose)
        except ConversionError as exc:
            self.get_logger().error(f'initial pose rejected: {exc}')
            return
        self.session.start_pose = camera_start_pose(self.T_base_cam, T_map_base)
        self.get_logger().info(f'initial pose: base at {np.round(T_map_base[:3, 3], 3).tolist()} in {self.map_frame}')

    def _on_frame(self, stamp_ns, rgb, depth, intr) -> None:
        if stamp_ns in self.restored_stamps:     # tracked before a restart, sent again by a lockstep replay
            self.restored_stamps.discard(stamp_ns)
            self.get_logger().info(f'frame {stamp_ns} was tracked before the restart: acknowledged, not tracked again')
            if self.lockstep:
                self.ack_pub.publish(Header(stamp=ns_to_stamp(stamp_ns)))
            return
        if not self.lockstep and self.queue:
            self.queue.clear()                # live: a newer frame supersedes an untracked one
            self.dropped += 1
            self.dropped_since_tracked = True
        self.queue.append((stamp_ns, rgb, depth, intr))

    def _on_skipped_frame(self, stamp_ns: int, held: bool) -> None:
        """A frame rejected or held by the input: lockstep acknowledges it, so the player goes on (a held frame
        is not acknowledged again when it is tracked)."""
        if not self.lockstep:
            return
        if held or stamp_ns not in self.acked_early:
            self.ack_pub.publish(Header(stamp=ns_to_stamp(stamp_ns)))
        if held:
            self.acked_early.add(stamp_ns)
        else:
            self.acked_early.discard(stamp_ns)

    def _on_model_cloud(self, msg: PointCloud2) -> None:
        try:
            state = msg_to_cloud_state(msg)
        except ConversionError as exc:
            self.get_logger().error(f'active submap model rejected: {exc}')
            return
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.pending_cloud[stamp] = (msg.header.frame_id, state)
        self._pair_model()

    def _on_decoders(self, msg: Float32MultiArray) -> None:
        try:
            stamp, _, tensors = multiarray_to_tensors(msg)
        except ConversionError as exc:
            self.get_logger().error(f'active submap decoders rejected: {exc}')
            return
        self.pending_decoders[stamp] = tensors
        self._pair_model()

    def _pair_model(self) -> None:
        common = set(self.pending_cloud) & set(self.pending_decoders)
        if not common:
            return
        stamp = max(common)
        frame_id, state = self.pending_cloud.pop(stamp)
        decoders = self.pending_decoders.pop(stamp)
        for pending in (self.pending_cloud, self.pending_decoders):     # halves older than a pair never pair
            for old in [k for k in pending if k < stamp]:
                del pending[old]
        try:
            submap_id = topics.submap_id(frame_id)
            model = self.session.make_model(state, decoders, submap_id, stamp)
        except (ValueError, IndexError) as exc:
            self.get_logger().error(f'active submap model ({frame_id}) not usable: {exc}')
            return
        self.models[stamp] = model
        if self.resync_after is not None and stamp > self.resync_after and self.session.frames:
            self.resync_after, self.waive_until = None, self.session.frames[-1].stamp_ns
            self.get_logger().info('the mapper maps this tracker\'s frames again: models are awaited from the next '
                                   'mapped frame on')
        while len(self.models) > 8:
            del self.models[min(self.models)]
        if not self.lockstep:
            self.session.model = model

    def _on_corrections(self, msg: PoseArray) -> None:
        try:
            corr = pose_array_to_corrections(msg)
        except ValueError as exc:
            self.get_logger().error(f'corrections rejected: {exc}')
            return
        if self.session.apply_corrections(corr) and self.session.frames:
            self.get_logger().info(f'loop-closure corrections for {len(corr)} submaps: path re-based')
            self._publish_path(ns_to_stamp(self.session.frames[-1].stamp_ns))

    def _reset(self) -> str:
        """A fresh session (submap ids from 0, the map anchored at the next frame's start pose) and no model,
        queued frame or correction of the old graph."""
        n = len(self.session.frames)
        self.session = self._new_session(self.session.start_pose)
        if self.checkpoint is not None:
            self.checkpoint.clear()
        self.restored_stamps.clear()
        self.resync_after, self.waive_until = None, -1
        self.queue.clear()
        self.models.clear()
        self.pending_cloud.clear()
        self.pending_decoders.clear()
        self.last_base = None
        self.odom_offset = np.eye(4)
        self.input.restart()
        return f'{n} tracked frames dropped'

    def _health(self) -> tuple:
        """/diagnostics: WARN while the newest pose is not the solver's (no model yet, a failed solve)."""
        frames = self.session.frames
        values = {'frames_tracked': len(frames), 'frames_dropped': self.dropped, 'frames_rejected': self.input.rejected,
                  'frames_not_received': self.input.not_received, 'frames_unpaired': self.input.unpaired,
                  **{f'frames_rejected_{k}': n for k, n in self.input.rejected_by.items()},
                  'frames_queued': len(self.queue), **self.session.stats()}
        if not frames:
            return OK, 'waiting for frames', values
        last = frames[-1]
        values['submap'] = last.submap_id
        if self.session.loss is not None:
            return ERROR, f'lost after frame {last.index}: {self.session.loss.reason}; relocalizing', values
        if last.fallback and last.fallback != 'odometry mode':
            return WARN, f'frame {last.index}: {last.fallback}', values
        return OK, 'tracking', values

    def _set_publish_tf(self, on: bool) -> str | None:
        if on and self.tf_pubs is None:
            self.tf_pubs = self._tf_publishers()
            return None if self.tf_pubs is not None else 'tf2_msgs is not installed'
        if not on:
            self.tf_pubs = None
        return None

    def _set_odom_max_gap(self, seconds: float) -> str | None:
        if self.external is not None:
            self.external.max_gap_ns = int(seconds * 1e9)
        return None

    def _tf_publishers(self):
        """(/tf, /tf_static) publishers with tf2_ros's QoS, or None when tf2_msgs is not installed
        (scripts/build_tf2_msgs.sh builds it where no ROS install provides it)."""
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            self.get_logger().error('tf2_msgs is not installed: no TF is published (scripts/build_tf2_msgs.sh)')
            return None
        from rclpy.qos import DurabilityPolicy, QoSProfile
        static = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.static_sent = False
        return (TFMessage, self.create_publisher(TFMessage, '/tf', 100),
                self.create_publisher(TFMessage, '/tf_static', static))

    def _publish_tf(self, f, stamp, camera_frame: str) -> None:
        """map -> odom (the active submap's correction, and the jumps of relocalizations), odom -> base,
        map -> submap_<id> for every submap so
        far (re-sent with each frame: a TF buffer forgets after 10 s), and once base -> camera on /tf_static."""
        TFMessage, tf_pub, static_pub = self.tf_pubs
        if not self.static_sent:
            static_pub.publish(TFMessage(transforms=[
                matrix_to_transform(self.T_base_cam, stamp, self.base_frame, camera_frame)]))
            self.static_sent = True
        edges = [matrix_to_transform(self.session.correction(f.submap_id) @ np.linalg.inv(self.odom_offset), stamp,
                                     self.map_frame, self.odom_frame),
                 matrix_to_transform(base_pose(self.odom_offset @ f.T_local, self.T_base_cam), stamp, self.odom_frame,
                                     self.base_frame)]
        edges += [matrix_to_transform(self.session.correction(i), stamp, self.map_frame, topics.submap_frame(i))
                  for i in range(f.submap_id + 1)]
        tf_pub.publish(TFMessage(transforms=edges))

    def _odometry(self, f, stamp):
        """REP-105 odometry: the base in odom (continuous through loop closures), the frame's covariance,
        the twist by finite differences against the previous frame."""
        T_odom_cam = self.odom_offset @ f.T_local
        T_base = base_pose(T_odom_cam, self.T_base_cam)
        cov = None
        if f.covariance is not None:          # local axes turned into odom's
            R = np.kron(np.eye(2), self.odom_offset[:3, :3])
            cov = world_covariance_to_base(R @ f.covariance @ R.T, T_odom_cam, self.T_base_cam)
        lin = ang = None
        if self.last_base is not None:
            lin, ang = twist(self.last_base[1], T_base, (f.stamp_ns - self.last_base[0]) * 1e-9)
        self.last_base = (f.stamp_ns, T_base)
        return matrix_to_odometry(T_base, stamp, self.odom_frame, self.base_frame, cov, lin, ang)

    def _publish_path(self, stamp) -> None:
        """Every tracked frame under the current corrections: at most every path_period seconds while tracking
        (a whole path per frame grows with the run: 35 ms per 1000 poses), at once after a correction."""
        self.path_sent = time.monotonic()
        frames = self.session.frames
        self.path_pub.publish(matrices_to_path([x.stamp_ns * 1e-9 for x in frames], self.session.map_poses(),
                                               self.map_frame, stamp))

    # --- main loop ---------------------------------------------------------------------------------------
    def _model_ready(self) -> bool:
        """Lockstep: track against exactly the model of the last frame mapped before this one (less the
        lag), whatever else has arrived meanwhile, so that runs repeat."""
        need = self.session.last_mapping_stamp(len(self.session.frames), self.model_lag)
        if need is None:
            return True
        if need in self.models:
            self.session.model = self.models[need]
            return True
        if self.models and (self.resync_after is not None or need <= self.waive_until):
            self.session.model = self.models[max(self.models)]
            return True
        return False

    def run(self, spin_once) -> None:
        waited_since = self._odom_waited = None
        while True:
            # a frame that can be tracked goes at once; otherwise wait for a callback (a frame, a model): spin_once
            # returns as soon as one has run, and polling every 5 ms cost 14 % of a core while waiting
            spin_once(0.0 if self.queue and waited_since is None and self._odom_waited is None else 0.05)
            if not self.queue:
                continue
            if not self.lockstep:         # live: take in what arrived meanwhile, so the newest frame is tracked
                for _ in range(LIVE_DRAIN_CALLBACKS):
                    spin_once(0.0)
            if self.lockstep:
                self._watch_mapper()
            if self.lockstep and not self._model_ready():
                waited_since = waited_since or time.monotonic()
                if time.monotonic() - waited_since < self.model_wait:
                    continue
                self.get_logger().error(f'no model for the last mapped frame within {self.model_wait} s: '
                                        'tracking against the newest one held')
                if self.models:
                    self.session.model = self.models[max(self.models)]
            if self.lockstep and not self._odometry_ready(self.queue[0][0]):
                continue
            waited_since = None
            self._track(*self.queue.popleft())

    def _odometry_ready(self, stamp_ns: int) -> bool:
        """Lockstep: a frame waits (up to 1 s) for an external odometry sample at or after its stamp, which
        a replay sends beside the images but DDS may deliver after them."""
        if self.external is None or self.external.newest_ns() >= stamp_ns:
            self._odom_waited = None
            return True
        self._odom_waited = self._odom_waited or time.monotonic()
        return time.monotonic() - self._odom_waited > 1.0

    def _track(self, stamp_ns, rgb, depth, intr) -> None:
        t0 = time.monotonic()
        motion = None
        if self.external is not None and self.session.frames:
            motion = self.external.camera_motion(self.session.frames[-1].stamp_ns, stamp_ns)
            if motion is None:
                self.get_logger().warning('external odometry stale at this frame: RGB-D odometry prior instead',
                                          throttle_duration_sec=10.0)
        was_lost = self.session.loss is not None
        # a frame dropped here or one the input never delivered (a busy node's best-effort queue overwritten:
        # half the frames live at --rate 0.5; a corrupt or blank frame) is a wider step alike
        missed = self.input.missed
        f = self.session.track(rgb, depth, intr, stamp_ns, motion,
                               self.dropped_since_tracked or missed > self.missed_at_track)
        self.dropped_since_tracked, self.missed_at_track = False, missed
        stamp = ns_to_stamp(stamp_ns)
        self._publish_status(f, stamp)
        if f.lost:
            self._on_lost(f, was_lost, stamp)
            return
        if f.status != 'tracking':
            self.get_logger().warning(f'frame {f.index}: {f.fallback}')
            self.diagnostics.publish()
            self.last_base = None          # the pose jumped: no twist from a difference across the loss
            frames = self.session.frames
            if len(frames) > 1:            # odom holds the last pose before the loss; map -> odom takes the jump
                self.odom_offset = self.odom_offset @ frames[-2].T_local @ np.linalg.inv(f.T_local)
        if self.checkpoint is not None:
            self.writes.attempt(f'the checkpoint to {self.checkpoint.root}', self.checkpoint.append, f, rgb, depth, intr)
            self.writes.attempt(f'the keyframes to {self.checkpoint.root}', self.checkpoint.sync_keyframes,
                                self.session.keyframes.keyframes)
        self.t_track += time.monotonic() - t0
        if f.new_submap:
            kf = matrix_to_pose_stamped(f.T_local, stamp, topics.submap_frame(f.submap_id))
            self.kf_pub.publish(kf)
            self.get_logger().info(f'frame {f.index}: global keyframe, submap {f.submap_id}')
        link = f.link
        if link is not None:
            self.get_logger().info(f'frame {f.index}: place link to submap {link.submap_id} (keyframe '
                                   f'{link.keyframe}), for the loop closer to join the submap chains')
        self.local_pub.publish(record_to_msg(TrackedFrameRecord(
            stamp_ns, f.submap_id, f.T_local, f.schedule, f.chain_start,
            link.submap_id if link else -1, link.T_submap_cam if link else None)))
        self.pose_pub.publish(matrix_to_pose_stamped(f.T_wc, stamp, self.map_frame))
        self.posed_at.append((stamp_ns, time.time()))
        self.odom_pub.publish(self._odometry(f, stamp))
        if self.tf_pubs is not None:
            self._publish_tf(f, stamp, self.camera_frame or self.input.frame_id or topics.CAMERA_OPTICAL_FRAME)
        if time.monotonic() - self.path_sent >= self.path_period:
            self._publish_path(stamp)
        if self.lockstep and stamp_ns not in self.acked_early:
            self.ack_pub.publish(Header(stamp=stamp))
        self.acked_early.discard(stamp_ns)
        if f.fallback == 'no model yet':
            self.get_logger().warning(f'frame {f.index}: no model yet, pose from the motion prior only')
        if f.index % 30 == 0:
            st = self.session.stats()
            self.get_logger().info(f'frame {f.index}: loss {f.loss:.4f}, {f.valid_rays} rays, {f.iterations} '
                                   f'iterations{", fallback: " + f.fallback if f.fallback else ""}; '
                                   f'{self.t_track / (f.index + 1):.2f} s/frame, {st["frames_fallback"]} fallbacks, '
                                   f'{self.dropped} dropped')

    def _on_lost(self, f, was_lost: bool, stamp) -> None:
        """A frame without a pose: nothing goes to the mapper or the loop closer (no mapping or loop-closure
        integration while lost), no pose is published; lockstep acknowledges it."""
        if not was_lost:
            self.get_logger().error(f'tracking lost at frame {f.index} ({f.fallback[len("lost: "):]}): no pose, '
                                    'mapping and loop closure paused while each frame is relocalized against the '
                                    f'keyframes; a new submap chain after {self.cfg.tracking.new_chain_after} '
                                    'frames with depth')
            self.diagnostics.publish()
        if self.lockstep and f.stamp_ns not in self.acked_early:
            self.ack_pub.publish(Header(stamp=stamp))
        self.acked_early.discard(f.stamp_ns)

    def _publish_status(self, f, stamp) -> None:
        """/loopy/tracking_status, the companion of /loopy/pose: each frame's tracking state at its stamp."""
        level = {'tracking': OK, 'lost': ERROR}.get(f.status, WARN)
        values = {'status': f.status, 'frame': f.index, 'submap': f.submap_id, 'fallback': f.fallback,
                  'frames_lost': self.session.frames_lost, 'chain_start': int(f.chain_start),
                  'place_link': f.link.submap_id if f.link else -1}
        self.status_pub.publish(diagnostic_array(self.diagnostics.name, level, f.status, values, stamp,
                                                 self.map_frame))

    def finish(self) -> None:
        frames = self.session.frames
        self.get_logger().info(f'{len(frames)} frames tracked, {self.session.frames_lost} lost, '
                               f'{self.dropped} dropped, '
                               f'{self.input.rejected} rejected, {self.session.prior.odometry_failures} '
                               f'odometry failures, {self.session.prior.model_failures} model alignment failures')
        if self.output_dir and frames:
            out = Path(self.output_dir) / 'tracker'
            if self.writes.attempt(f'the trajectory to {out}', self._write_outputs, out):
                self.get_logger().info(f'trajectory saved to {out / "trajectory.txt"}')

    def _write_outputs(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        frames = self.session.frames
        write_tum_trajectory(out / 'trajectory.txt', [x.stamp_ns * 1e-9 for x in frames], self.session.map_poses())
        stats = {**self.session.stats(), 'frames_superseded': self.dropped, 'frames_rejected': self.input.rejected,
                 'frames_rejected_by_reason': dict(self.input.rejected_by),
                 'frames_not_received': self.input.not_received, 'frames_unpaired': self.input.unpaired}
        write_text(out / 'tracking_stats.json', json.dumps(stats, indent=2) + '\n')
        write_text(out / 'posed_at.json', json.dumps(self.posed_at) + '\n')


def main(args=None) -> int:
    return run_node(TrackerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
