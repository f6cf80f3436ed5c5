"""The tracker's state over a stream: the active submap model it last received, the poses so far, the
motion prior, and the global keyframe (new submap) decisions. ROS-free; the node feeds it frames and models.

Poses are tracked in the active submap's frame (the frame its points were mapped in) and reported in
``map`` through that submap's loop-closure correction.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from loopy_mapper.decoders import Decoders
from loopy_mapper.frame import prepare_frame
from loopy_mapper.mapping import preload_optimizer_runtime
from loopy_mapper.neural_point_cloud import NeuralPointCloud
from loopy_mapper.submap import needs_new_submap
from loopy_msgs_py.camera_model import Intrinsics
from loopy_msgs_py.corrections import correction_of
from loopy_msgs_py.frames import OPTICAL_IN_BASE, camera_start_pose
from loopy_msgs_py.mapping_schedule import FrameSchedule, MappingSchedule
from loopy_msgs_py.rotation import rotation_angle_deg
from loopy_msgs_py.slam_config import SlamConfig

from .motion_prior import MotionPrior
from .relocalization import KeyframeDatabase
from .tracking import FrameTracker

TRACKING_MODES = ('neural', 'odometry')     # the prior refined by the solver, or the prior alone
ODOMETRY_POINT_STD_M = 0.01     # scales Open3D's (unit-noise) odometry information into a covariance
UNKNOWN_POSE_STD = 1.0          # m and rad: the covariance of a pose no solver or odometry backs


@dataclass
class PlaceLink:
    """A frame registered (ORB + PnP, refined by RGB-D odometry) against a keyframe of an earlier submap chain:
    where it puts this frame's camera in that keyframe's submap. The loop closer refines it into a loop edge
    (ICP of the two submaps from it), which joins the chains."""
    submap_id: int
    T_submap_cam: np.ndarray
    keyframe: int               # the keyframe's frame index


@dataclass
class TrackedFrame:
    index: int
    stamp_ns: int
    T_wc: np.ndarray            # in map
    T_local: np.ndarray         # in the active submap's frame
    submap_id: int
    schedule: FrameSchedule     # new submap (a global keyframe that starts ``submap_id``), mapped, local keyframe
    tracked: bool               # True: the solver ran against a model (see fallback for its outcome)
    loss: float
    valid_rays: int
    iterations: int = 0         # solver iterations run
    fallback: str = ''          # why the pose is the motion prior's guess ('' = the solver's pose)
    track_s: float = 0.0        # seconds the guess and the solver took
    covariance: np.ndarray | None = None  # 6x6 over (rotation, translation) increments in the local frame
    status: str = 'tracking'    # 'tracking', 'relocalized', 'new_chain' or 'lost' (a lost frame has no pose)
    chain_start: bool = False   # starts a new chain's submap, not linked by odometry to the one before
    link: PlaceLink | None = None
    solver_step: tuple = (0.0, 0.0)  # (m, deg): how far the solver moved the pose from the motion prior's

    @property
    def lost(self) -> bool:
        return self.status == 'lost'

    @property
    def new_submap(self) -> bool:
        return self.schedule.new_submap

    @property
    def mapping(self) -> bool:
        return self.schedule.mapping


@dataclass
class Loss:
    """Tracking lost: why, the frames lost so far, and how many of them had depth to relocalize with."""
    reason: str
    frames: int = 0
    tried: int = 0


@dataclass
class Model:
    cloud: NeuralPointCloud
    decoders: Decoders
    submap_id: int
    stamp_ns: int


def pose_step(A: np.ndarray, B: np.ndarray) -> tuple:
    """(m, deg) between two camera poses: the centres' distance and the relative rotation's angle."""
    return float(np.linalg.norm(B[:3, 3] - A[:3, 3])), rotation_angle_deg(A[:3, :3].T @ B[:3, :3])


class TrackingSession:
    def __init__(self, cfg: SlamConfig, start_pose: np.ndarray | None = None):
        if cfg.tracking.mode not in TRACKING_MODES:
            raise ValueError(f'tracking_mode must be one of {TRACKING_MODES}, got {cfg.tracking.mode!r}')
        self.cfg = cfg
        if cfg.tracking.mode == 'neural' and cfg.tracking.solver == 'adam':
            preload_optimizer_runtime()
        self.theta, self.sigma = cfg.submaps.translation_m, cfg.submaps.rotation_deg
        self.tracker = FrameTracker(cfg)
        self.prior = MotionPrior.from_config(cfg.tracking)
        # the first camera pose in map: the base (x forward, z up) at the identity, unless given
        self.start_pose = camera_start_pose(OPTICAL_IN_BASE) if start_pose is None else start_pose
        self.model: Model | None = None
        self.local_poses: list[np.ndarray] = []
        self.frames: list[TrackedFrame] = []
        self.submap_id = -1
        self.keyframe_local: np.ndarray | None = None
        self.corrections: dict[int, np.ndarray] = {}     # T_map<-submap from the loop closer
        self.schedule = MappingSchedule(cfg.mapping.every, cfg.mapping.keyframe_every)
        self.external_frames = 0        # frames whose prior motion came from another odometry source
        self.frames_after_gaps = 0      # frames tracked across dropped or undelivered ones (a wider step)
        tc = cfg.tracking
        self.keyframes = KeyframeDatabase(tc.reloc_min_inliers, tc.odometry_depth_max, self.prior.depth_min)
        self.loss: Loss | None = None
        self.frames_lost = 0
        self.relocalized_after: list[int] = []      # frames lost before each relocalization
        self.chains = 1
        self.last_images: tuple | None = None       # (index, rgb, depth, intrinsics) of the last tracked frame
        self.linked_submap = -1                     # the last submap that got a place link

    def resume(self, frames: list[TrackedFrame], recent: list[tuple], keyframes: list = ()) -> None:
        """A restarted tracker's state: the frames its checkpoint kept (loopy_tracker.checkpoint), the schedule
        replayed over them, the motion prior rebuilt from ``recent`` (rgb, depth, intrinsics, T_local), and the
        relocalization ``keyframes`` it saved (those of frames it no longer holds left out)."""
        for f in frames:
            self.schedule.step(f.index, f.new_submap)
            self.chains += f.chain_start
            if f.new_submap:
                self.submap_id, self.keyframe_local = f.submap_id, f.T_local.copy()
        self.frames = list(frames)
        self.local_poses = [f.T_local for f in frames]
        if frames:
            self.prior.resume(recent, frames[0].T_local)
        if keyframes:
            self.keyframes.keyframes = [kf for kf in keyframes if kf.index < len(frames)]
            return
        by_pose = {id(f.T_local): f.index for f in frames}
        for rgb, depth, intr, T in recent:      # without saved keyframes, the newest frames are the only ones
            if id(T) in by_pose:
                self.keyframes.add(by_pose[id(T)], rgb, depth, intr, self.chains - 1)

    def make_model(self, cloud_state: dict, decoder_arrays: dict, submap_id: int, stamp_ns: int) -> Model:
        """A received model, ready to track against (assign it to ``model``); ValueError when its parts do
        not fit this configuration's decoders."""
        dim = self.cfg.points.feature_dim
        if cloud_state['f_geo'].shape[1] != dim:
            raise ValueError(f"model features are {cloud_state['f_geo'].shape[1]}-dimensional, the decoders take {dim}")
        dec = Decoders(dim, color_hidden=self.cfg.points.color_hidden).load_arrays(decoder_arrays).to(self.cfg.device)
        dec.requires_grad_(False)
        return Model(NeuralPointCloud.from_state(cloud_state, self.cfg.device), dec, submap_id, stamp_ns)

    def last_mapping_stamp(self, before_index: int, lag: int = 0) -> int | None:
        """Stamp of the latest frame mapped at least ``lag`` frames before frame ``before_index`` - 1 (lockstep
        waits for its model; a lag lets mapping run while the next frames are tracked, as live)."""
        for f in reversed(self.frames[:max(before_index - lag, 1)]):   # never without the first model
            if f.mapping:
                return f.stamp_ns
        return None

    def track(self, rgb_u8: np.ndarray, depth_m: np.ndarray, intr: Intrinsics, stamp_ns: int,
              external_motion: np.ndarray | None = None, after_drops: bool = False) -> TrackedFrame:
        """``external_motion``: T_prev<-cur of the camera from another odometry source, the prior's motion.
        ``after_drops``: frames were dropped since the last one (a live tracker that falls behind)."""
        k = len(self.frames)
        t0 = time.perf_counter()
        if self.loss is not None:
            return self._recover(rgb_u8, depth_m, intr, stamp_ns, t0)
        velocity = after_drops and self.cfg.tracking.velocity_after_drops
        guess = self.prior.guess(rgb_u8, depth_m, intr, self.local_poses, external_motion,
                                 self._predicted_motion(stamp_ns) if velocity else None, after_drops)
        self.external_frames += external_motion is not None
        self.frames_after_gaps += bool(after_drops and k)
        reason = self._loss_reason(depth_m) if k and self.cfg.tracking.relocalization else ''
        if reason:
            self.prior.lose()
            self.loss = Loss(reason)
            last = self.last_images
            if last is not None and not any(kf.index == last[0] for kf in self.keyframes.keyframes):
                self.keyframes.add(*last, self.chains - 1)   # where the camera just was: the likeliest match
            return self._recover(rgb_u8, depth_m, intr, stamp_ns, t0)
        loss, valid, tracked, iters, fallback = float('nan'), 0, False, 0, ''
        cov = self._prior_covariance()
        if k == 0:
            T, cov = self.start_pose.copy(), np.zeros((6, 6))
        elif self.cfg.tracking.mode == 'odometry':
            T, fallback = guess, 'odometry mode'
        elif self.model is None or len(self.model.cloud) == 0:
            T, fallback = guess, 'no model yet'
        else:
            pf = prepare_frame(rgb_u8, depth_m, intr, self.cfg.points, self.cfg.device)
            with torch.enable_grad():
                res = self.tracker.track(self.model.cloud, self.model.decoders, pf, guess)
            T, loss, valid, tracked, iters = res.T_wc, res.loss, res.valid_rays, True, res.iterations
            fallback = '' if res.converged else 'solver did not improve on the guess'
            step = pose_step(guess, T)
            if res.converged and res.covariance is not None:
                cov = res.covariance
        link = None
        self.last_images = (k, rgb_u8, depth_m, intr)
        if k % self.cfg.tracking.reloc_keyframe_every == 0 and self.cfg.tracking.relocalization:
            link = self._link(rgb_u8, depth_m, intr)
            self.keyframes.add(k, rgb_u8, depth_m, intr, self.chains - 1)
        f = self._append(k, stamp_ns, T, tracked, loss, valid, iters, fallback, t0, cov, link=link)
        if tracked:
            f.solver_step = step
        return f

    def _predicted_motion(self, stamp_ns: int) -> np.ndarray | None:
        """T_prev<-cur by constant velocity over the last two frames, scaled to this frame's time gap; None after
        a loss, whose jump is no velocity. The odometry starts from it only across dropped frames: one frame
        period is within its reach from no motion, and there the velocity hurts a real camera that turns back
        and forth (fr1/rpy, prior alone: 4.67 cm and a loss against 2.96 cm; bundled bag 8.09 against 8.68 cm),
        while five periods of the bag (9 degrees, 16 cm) are not (30 lost frames from no motion, 0 from it)."""
        if len(self.frames) < 2 or self.frames[-1].status != 'tracking':
            return None
        (a, b), t = self.frames[-2:], stamp_ns
        if not (a.stamp_ns < b.stamp_ns < t):
            return None
        V = np.linalg.inv(a.T_local) @ b.T_local
        ratio = (t - b.stamp_ns) / (b.stamp_ns - a.stamp_ns)
        P = np.eye(4)
        P[:3, :3] = Rotation.from_rotvec(Rotation.from_matrix(V[:3, :3]).as_rotvec() * ratio).as_matrix()
        P[:3, 3] = V[:3, 3] * ratio
        return P

    def _link(self, rgb_u8, depth_m, intr) -> PlaceLink | None:
        """In a chain after the first, one place link per submap against the keyframes of the other chains:
        BoW + FPFH registration alone did not join the kidnapped bundled bag's chains (its one cross-chain loop
        was a 164 degree mis-registration)."""
        if self.chains == 1 or self.linked_submap == self.submap_id:
            return None
        r = self.keyframes.query(rgb_u8, depth_m, intr, other_than_chain=self.chains - 1)
        if r is None:
            return None
        kf = self.frames[r.index]
        self.linked_submap = self.submap_id
        return PlaceLink(kf.submap_id, kf.T_local @ r.T_kf_cur, r.index)

    def _append(self, k, stamp_ns, T, tracked, loss, valid, iters, fallback, t0, cov,
                status='tracking', link: PlaceLink | None = None) -> TrackedFrame:
        """A frame with its pose. Relocalized and new-chain frames start a submap that is not linked to the one
        before by odometry (``chain_start``): the motion across the loss is unknown, so only loop closures (the
        place link first) may place it. Linked by odometry, the covered bundled bag's relocalized submap moved
        with the drift correction of the submaps before the loss."""
        self.local_poses.append(T)
        chain_start = status in ('new_chain', 'relocalized')
        new_submap = k == 0 or chain_start or needs_new_submap(T, self.keyframe_local, self.theta, self.sigma)
        if new_submap:
            self.submap_id += 1
            self.keyframe_local = T.copy()
        f = TrackedFrame(k, stamp_ns, self.correction(self.submap_id) @ T, T, self.submap_id,
                         self.schedule.step(k, new_submap), tracked, loss, valid, iters, fallback,
                         time.perf_counter() - t0, cov, status, chain_start, link)
        self.frames.append(f)
        return f

    def _loss_reason(self, depth_m: np.ndarray) -> str:
        """Why this frame cannot be tracked ('' when it can): too little depth, or no measured motion (the
        frame-to-frame odometry and the model alignment both failed, or the odometry alone without a model)."""
        if not self._has_depth(depth_m):
            return f'less than {self.cfg.tracking.min_depth_fraction:.0%} of the pixels have depth'
        if not self.prior.measured:
            return 'the odometry and the model alignment both failed'
        return ''

    def _has_depth(self, depth_m: np.ndarray) -> bool:
        tc = self.cfg.tracking
        ok = np.isfinite(depth_m) & (depth_m > self.prior.depth_min) & (depth_m < tc.odometry_depth_max)
        return ok.mean() >= tc.min_depth_fraction

    def _recover(self, rgb_u8, depth_m, intr, stamp_ns, t0) -> TrackedFrame:
        """A frame while lost: relocalized against the keyframes, or the start of a new chain once
        ``new_chain_after`` frames with depth failed, or lost (not appended: it has no pose)."""
        k, tc, loss = len(self.frames), self.cfg.tracking, self.loss
        if self._has_depth(depth_m):
            r = self.keyframes.query(rgb_u8, depth_m, intr)
            if r is not None:
                kf = self.frames[r.index]
                to_local = np.linalg.inv(self.correction(self.submap_id))
                T_map = self.correction(kf.submap_id) @ kf.T_local @ r.T_kf_cur
                T = self.prior.restart(rgb_u8, depth_m, intr, to_local @ T_map, keep_model=True)
                # the link: the registration against the keyframe itself (the model holds the drift of the
                # frames it integrated: on the covered test, the model-aligned pose was 4.2 cm off frame 0's)
                link = PlaceLink(kf.submap_id, kf.T_local @ r.T_kf_cur, r.index)
                self.relocalized_after.append(loss.frames)
                self.loss = None
                self.chains += 1
                self.keyframes.add(k, rgb_u8, depth_m, intr, self.chains - 1)
                return self._append(k, stamp_ns, T, False, float('nan'), 0, 0,
                                    f'relocalized against frame {r.index} ({r.inliers} inliers)', t0,
                                    self._prior_covariance(), 'relocalized', link)
            loss.tried += 1
            if loss.tried > tc.new_chain_after:
                T = self.prior.restart(rgb_u8, depth_m, intr, self.local_poses[-1], keep_model=False)
                self.loss = None
                self.chains += 1
                self.keyframes.add(k, rgb_u8, depth_m, intr, self.chains - 1)
                return self._append(k, stamp_ns, T, False, float('nan'), 0, 0,
                                    f'new chain after {loss.frames} lost frames', t0,
                                    np.eye(6) * UNKNOWN_POSE_STD ** 2, 'new_chain')
        self.frames_lost += 1
        loss.frames += 1
        last = self.frames[-1]
        return TrackedFrame(k, stamp_ns, last.T_wc, last.T_local, last.submap_id, FrameSchedule(k, False, False, False),
                            False, float('nan'), 0, 0, f'lost: {loss.reason}', time.perf_counter() - t0, None, 'lost')

    def _prior_covariance(self) -> np.ndarray:
        """The motion prior's uncertainty: its frame-to-frame odometry's information turned into the local
        frame's axes (as if about the camera centre: the lever arm is one frame's motion), or a broad one."""
        info = self.prior.information
        if info is not None and self.local_poses:
            try:
                cov = np.linalg.inv(info) * ODOMETRY_POINT_STD_M ** 2
            except np.linalg.LinAlgError:
                cov = None
            if cov is not None and np.all(np.isfinite(cov)):
                R = np.kron(np.eye(2), self.local_poses[-1][:3, :3])
                return R @ cov @ R.T
        return np.eye(6) * UNKNOWN_POSE_STD ** 2

    def stats(self) -> dict:
        """Tracking health over the stream so far (metrics.json keys)."""
        fr = self.frames[1:]                     # frame 0 is the start pose, not tracked
        solved = [f for f in fr if f.tracked]
        return {'tracking_mode': self.cfg.tracking.mode, 'tracking_solver': self.cfg.tracking.solver,
                'frames_fallback': sum(1 for f in fr if f.fallback),
                'track_iters_mean': float(np.mean([f.iterations for f in solved])) if solved else 0.0,
                'track_s_mean': float(np.mean([f.track_s for f in fr])) if fr else 0.0,
                'odometry_method': self.cfg.tracking.odometry_method,
                'odometry_failures': self.prior.odometry_failures, 'model_failures': self.prior.model_failures,
                'external_odometry_frames': self.external_frames, 'frames_after_gaps': self.frames_after_gaps,
                'frames_lost': self.frames_lost,
                'relocalizations': len(self.relocalized_after),
                'frames_to_relocalize': list(self.relocalized_after), 'submap_chains': self.chains,
                'place_links': sum(f.link is not None for f in self.frames)}

    def correction(self, submap_id: int) -> np.ndarray:
        """T_map<-submap (loopy_msgs_py.corrections)."""
        return correction_of(self.corrections, submap_id)

    def apply_corrections(self, corrections: dict[int, np.ndarray]) -> bool:
        """Absolute corrections, so the same message twice changes nothing; True if any pose moved."""
        changed = any(sid not in self.corrections or not np.allclose(self.corrections[sid], T, atol=1e-9)
                      for sid, T in corrections.items())
        self.corrections = {sid: np.asarray(T, float).copy() for sid, T in corrections.items()}
        return changed

    def map_poses(self) -> list[np.ndarray]:
        """Every frame's pose in map under the current corrections (the corrected path)."""
        return [self.correction(f.submap_id) @ f.T_local for f in self.frames]
