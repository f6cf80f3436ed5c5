"""mapper_node: grows and optimises the neural point cloud submaps from tracked frames.

Subscribes: colour, depth, camera_info (synchronised) and /loopy/tracked_frames (each frame's pose in its
submap's frame and the tracker's schedule for it: new submap, mapped, local keyframe; joined with the images
by stamp; conversions.tracked_frame). After each mapping step it publishes the active
submap model for the tracker (/loopy/active_submap/model as PointCloud2 with multi-count feature fields,
/loopy/active_submap/decoders as Float32MultiArray; latched), the active submap's coloured cloud
(/loopy/submaps/cloud, frame submap_<id>) and the assembled map (/loopy/map, frame map, latched); finalize
publishes the mesh (/loopy/mesh, visualization_msgs/Marker TRIANGLE_LIST, frame map, latched).
Services (std_srvs/Trigger): ~/finalize (end of capture: feature fusion, refinement, renders, mesh; the
response message is the JSON of its figures), ~/save_map (mesh.ply, map.ply, trajectory.txt and the model as
safetensors to the ``save_dir`` parameter, default output_dir/mapper), ~/reset (drop every submap).
On shutdown it saves what it holds the same way. After each mapping step it writes a checkpoint
(``checkpoint_dir``, default save_dir/checkpoint; loopy_mapper.checkpoint) that a restarted mapper resumes from.
"""
from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import torch
from geometry_msgs.msg import PoseArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from loopy_msgs_py import topics
from loopy_msgs_py.conversions.mesh import mesh_marker_cdr
from loopy_msgs_py.conversions.model import cloud_state_to_msg, tensors_to_multiarray
from loopy_msgs_py.conversions.pointcloud import xyz_rgb_to_cloud
from loopy_msgs_py.conversions.pose import ns_to_stamp, pose_array_to_corrections
from loopy_msgs_py.conversions.tracked_frame import TrackedFrameRecord, msg_to_record
from loopy_msgs_py.corrections import dense_corrections
from loopy_msgs_py.graph_reset import offer_graph_reset
from loopy_msgs_py.node_diagnostics import OK, WARN, NodeDiagnostics
from loopy_msgs_py.node_runtime import declare, parameters_dict, run_node, settle_parameters
from loopy_msgs_py.output_files import WriteFailures
from loopy_msgs_py.rgbd_input import RGBDInput
from loopy_msgs_py.slam_config import load_preset

from .checkpoint import MapperCheckpoint
from .mapping_session import MappingSession
from .torch_device import default_device, resolve_device


class MapperNode(Node):
    def __init__(self):
        super().__init__('mapper', allow_undeclared_parameters=True,
                         automatically_declare_parameters_from_overrides=True)
        d = lambda name, default: declare(self, name, default)  # noqa: E731
        device, device_error = resolve_device(str(d('device', default_device())))
        if device_error:
            self.get_logger().error(device_error)
        torch.set_num_threads(max(int(d('threads', 1)), 1))
        self.output_dir = d('output_dir', '')
        self.save_dir = d('save_dir', str(Path(self.output_dir) / 'mapper') if self.output_dir else '')
        self.map_frame = d('map_frame', topics.MAP_FRAME)
        self.writes = WriteFailures(lambda text: self.get_logger().error(text))
        self.max_pending = int(d('max_pending_frames', 300))
        self.finalize_threads = int(d('finalize_threads', 2))
        params = parameters_dict(self)
        cfg = load_preset(str(params.get('preset', 'cpu')), params)
        cfg.device = device
        self.cfg = cfg
        self.session = MappingSession(cfg)
        checkpoint_dir = d('checkpoint_dir', str(Path(self.save_dir) / 'checkpoint') if self.save_dir else '')
        self.checkpoint = MapperCheckpoint(Path(checkpoint_dir)) if checkpoint_dir else None
        self.mesh = None
        self.images: dict[int, tuple] = {}        # stamp -> (rgb, depth, intrinsics), waiting for a pose
        self.poses: dict[int, TrackedFrameRecord] = {}     # stamp -> pose, submap and schedule
        self.t_map = 0.0
        self.resumed_at = -1                  # stamp of the checkpoint's last mapped frame (a restarted mapper)
        self.pending_corrections: dict | None = None
        self.finalizing: threading.Thread | None = None
        latched = topics.latched_qos()
        self.model_pub = self.create_publisher(PointCloud2, topics.relative(topics.ACTIVE_SUBMAP_MODEL), latched)
        self.dec_pub = self.create_publisher(Float32MultiArray, topics.relative(topics.ACTIVE_SUBMAP_DECODERS), latched)
        self.submap_pub = self.create_publisher(PointCloud2, topics.relative(topics.SUBMAP_CLOUDS), latched)
        self.map_pub = self.create_publisher(PointCloud2, topics.relative(topics.MAP_CLOUD), latched)
        self.mesh_pub = self.create_publisher(Marker, topics.relative(topics.MESH), latched)
        self.create_subscription(PointCloud2, topics.relative(topics.TRACKED_FRAMES), self._on_pose,
                                 topics.stream_qos())
        self.create_subscription(PoseArray, topics.relative(topics.CORRECTIONS), self._on_corrections, latched)
        self.input = RGBDInput(self, self._on_frame, hold=self.max_pending)
        settle_parameters(self, cfg)
        NodeDiagnostics(self, 'mapping', self._health)
        # its own callback group: the default group stays free while finalize awaits its worker
        self.create_service(Trigger, '~/finalize', self._srv_finalize, callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(Trigger, '~/save_map', self._srv_save)
        offer_graph_reset(self, self._reset)
        self.get_logger().info(f'mapping on {device}, preset {cfg.preset}: every {cfg.mapping.every} frames, '
                               f'{cfg.mapping.iters} iterations x {cfg.mapping.pixels} pixels, window '
                               f'{cfg.mapping.window}')
        if self.checkpoint is not None and self.checkpoint.exists():
            self._resume()

    def _resume(self) -> None:
        """A restarted mapper: the checkpoint of its last run, and that model published again (latched), so the
        tracker has it at once."""
        try:
            n, stamp = self.checkpoint.restore(self.session)
        except (OSError, ValueError, KeyError) as exc:
            self.get_logger().error(f'checkpoint in {self.checkpoint.root} not readable ({exc!r}): starting empty')
            self.session = MappingSession(self.cfg)
            return
        self.get_logger().info(f'resumed from the checkpoint in {self.checkpoint.root}: {n} submaps, '
                               f'{self.session.mapped} frames mapped')
        self.resumed_at = stamp
        self._publish_model(stamp)

    def _health(self) -> tuple:
        """/diagnostics: WARN when frames pile up without a pose (the tracker is behind or gone)."""
        s = self.session
        values = {'frames_received': s.frames, 'frames_mapped': s.mapped, 'submaps': len(s.submaps.submaps),
                  'frames_without_pose': len(self.images), 'frames_rejected': self.input.rejected,
                  'mapping_s_mean': round(self.t_map / s.mapped, 3) if s.mapped else 0.0}
        if len(self.images) > self.max_pending // 2:
            return WARN, f'{len(self.images)} frames waiting for a pose', values
        return OK, 'mapping' if s.mapped else 'waiting for frames', values

    def _on_frame(self, stamp_ns, rgb, depth, intr) -> None:
        self.images[stamp_ns] = (rgb, depth, intr)
        while len(self.images) > self.max_pending:
            old = min(self.images)
            del self.images[old]
            self.get_logger().error(f'frame {old} never got a pose: dropped (more than {self.max_pending} waiting)')

    def _on_pose(self, msg: PointCloud2) -> None:
        try:
            rec = msg_to_record(msg)
            if rec.stamp_ns > self.resumed_at:   # a restart hears the whole stream again (transient local)
                self.poses[rec.stamp_ns] = rec
        except ValueError as exc:
            self.get_logger().error(f'tracked frame rejected ({msg.header.frame_id!r}): {exc}')

    def _on_corrections(self, msg: PoseArray) -> None:
        """Loop closure: each submap moves rigidly (points and keyframes keep their submap coordinates)."""
        try:
            corr = pose_array_to_corrections(msg)
        except ValueError as exc:
            self.get_logger().error(f'corrections rejected: {exc}')
            return
        self.pending_corrections = corr

    def _apply_corrections(self) -> None:
        corr, self.pending_corrections = self.pending_corrections, None
        s = self.session.submaps
        full = dense_corrections(corr, len(s.submaps) - 1)
        if s.apply_corrections(full):
            xyz, rgb = self.session.map_cloud()
            self.map_pub.publish(xyz_rgb_to_cloud(xyz, rgb, self.map_frame, self.get_clock().now().to_msg()))
            self.get_logger().info(f'loop-closure corrections applied to {len(full)} submaps; map republished')

    def run(self, spin_once) -> None:
        ready = []
        while True:
            # a frame ready to map goes at once; otherwise wait: spin_once returns when a callback has run
            spin_once(0.0 if ready else 0.1)
            if self.finalizing is not None:     # the worker holds the session; frames wait
                time.sleep(0.05)
                continue
            if self.pending_corrections is not None:
                self._apply_corrections()
            ready = self._ready()
            if ready:
                self._process(ready[0])

    def _ready(self) -> list[int]:
        """Stamps of the frames held with both their images and their pose, oldest first."""
        return sorted(set(self.images) & set(self.poses))

    def _process(self, stamp: int) -> None:
        rgb, depth, intr = self.images.pop(stamp)
        rec = self.poses.pop(stamp)
        t0 = time.monotonic()
        info = self.session.add_frame(stamp, rgb, depth, intr, rec.T_local, rec.schedule, rec.submap_id)
        if info is None:
            return
        self._publish_model(stamp)
        if self.checkpoint is not None:
            self.writes.attempt(f'the checkpoint to {self.checkpoint.root}', self.checkpoint.write, self.session, stamp)
        self.t_map += time.monotonic() - t0
        if self.session.mapped % 10 == 1:
            self.get_logger().info(f'frame {rec.schedule.index}: submap {info["submap"]}, {info["points"]} '
                                   f'points (+{info["points_added"]}), window {info["window"]}, '
                                   f'loss {info["loss"]:.4f}, '
                                   f'{self.t_map / self.session.mapped:.2f} s/mapping')

    def _publish_model(self, stamp_ns: int) -> None:
        sub = self.session.submaps.active
        stamp = ns_to_stamp(stamp_ns)
        frame = topics.submap_frame(sub.id)
        self.model_pub.publish(cloud_state_to_msg(sub.cloud.state(), frame, stamp))
        self.dec_pub.publish(tensors_to_multiarray(self.session.decoders.arrays(), stamp_ns, frame))
        colors = self.session.submap_colors(sub)
        self.submap_pub.publish(xyz_rgb_to_cloud(sub.cloud.positions, colors, frame, stamp))
        xyz, rgb = self.session.map_cloud(colors)
        self.map_pub.publish(xyz_rgb_to_cloud(xyz, rgb, self.map_frame, stamp))

    # --- services ----------------------------------------------------------------------------------------
    async def _srv_finalize(self, request, response):
        """Runs on a worker thread while this coroutine waits, so the executor keeps serving the node (its
        parameters, diagnostics, incoming frames, which wait) meanwhile; progress is logged per stage."""
        if self.finalizing is not None:
            response.success, response.message = False, 'finalize is already running'
            return response
        # frames that arrived with their pose are mapped first, so finalize sees the whole capture
        while ready := sorted(set(self.images) & set(self.poses)):
            self._process(ready[0])
        if not self.session.submaps.submaps:
            response.success, response.message = False, 'nothing mapped yet'
            return response
        self.get_logger().info('finalize: feature fusion, refinement, renders, mesh')
        done = Future()
        self.finalizing = threading.Thread(target=self._finalize_worker, args=(done,), name='finalize')
        self.finalizing.start()
        await done
        self.finalizing.join()
        self.finalizing = None
        if isinstance(done.result(), Exception):
            response.success, response.message = False, f'finalize failed: {done.result()!r}'
            self.get_logger().error(response.message)
            return response
        mesh, stats, renders, views = done.result()
        self.mesh = mesh
        self.mesh_pub.publish(mesh_marker_cdr(np.asarray(mesh.vertices), np.asarray(mesh.triangles),
                                              np.asarray(mesh.vertex_colors), self.map_frame,
                                              self.get_clock().now().to_msg()))
        if self.save_dir and self._save(Path(self.save_dir)):
            self.writes.attempt(f'the finalize outputs to {self.save_dir}', self.session.write_finalize,
                                Path(self.save_dir), stats, renders, views)
        self.get_logger().info(f'finalize: {stats["points_before_fusion"]} -> {stats["points_after_fusion"]} points, '
                               f'held-back PSNR {stats["psnr_db_before_refinement"]:.2f} -> '
                               f'{stats.get("psnr_db", float("nan")):.2f} dB ({stats["held_back_views"]} views), '
                               f'mesh {stats["mesh_vertices"]} vertices')
        response.success, response.message = True, json.dumps(stats)
        return response

    def _finalize_worker(self, done: Future) -> None:
        threads = torch.get_num_threads()
        torch.set_num_threads(max(threads, int(self.finalize_threads)))   # tracking is over: use the cores
        try:
            done.set_result(self.session.finalize(lambda text: self.get_logger().info(f'finalize: {text}')))
        except Exception as exc:  # reported in the service response
            done.set_result(exc)
        finally:
            torch.set_num_threads(threads)

    def _srv_save(self, request, response):
        if not self.save_dir or not self.session.submaps.submaps:
            response.success = False
            response.message = 'no save_dir (set output_dir or save_dir)' if not self.save_dir else 'nothing mapped yet'
            return response
        response.success = self._save(Path(self.save_dir))
        response.message = self.save_dir if response.success else f'could not write {self.save_dir} (see the log)'
        return response

    def _reset(self) -> str:
        if self.finalizing is not None:
            return 'refused: finalize is running (reset again once it is done)'
        n = len(self.session.submaps.submaps)
        self.session = MappingSession(self.cfg)
        if self.checkpoint is not None:          # a restart after a reset must not bring the old map back
            shutil.rmtree(self.checkpoint.root, ignore_errors=True)
            self.checkpoint = MapperCheckpoint(self.checkpoint.root)
        self.resumed_at = -1
        self.images.clear()
        self.poses.clear()
        self.mesh = None
        self.input.restart()
        return f'{n} submaps dropped'

    def _save(self, out: Path) -> bool:
        """The map, model and trajectory to ``out``; False (reported once) when the disk refuses them."""
        try:
            written = self.session.write_outputs(out, self.mesh)
        except OSError as exc:
            self.writes.report(f'the map to {out}', exc)
            return False
        self.get_logger().info(f'saved to {out}: {written}')
        return True

    def finish(self) -> None:
        if self.finalizing is not None:
            self.get_logger().info('waiting for finalize to end before saving')
            self.finalizing.join()
            self.finalizing = None
        if self.pending_corrections is not None:
            self._apply_corrections()
        for stamp in self._ready():     # sent before the stop (or drained by it): mapped as the main loop would
            try:
                self._process(stamp)
            except Exception as exc:     # what is mapped already must still be saved
                self.get_logger().error(f'frame {stamp} not mapped on the way out: {type(exc).__name__}: {exc}')
                break
        s = self.session
        self.get_logger().info(f'{s.frames} frames received, {s.mapped} mapped, {len(s.submaps.submaps)} submaps, '
                               f'{len(self.images)} frames without a pose, {self.input.rejected} rejected')
        if self.save_dir and s.submaps.submaps:
            self._save(Path(self.save_dir))


def main(args=None) -> int:
    return run_node(MapperNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
