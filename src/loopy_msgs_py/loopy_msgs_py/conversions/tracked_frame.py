"""/loopy/tracked_frames: each tracked frame as one typed record, with the schedule the tracker decided for it.

A PointCloud2 of one point in the frame ``submap_<id>`` (the submap the frame belongs to; a viewer shows it as
the camera centre): ``x, y, z, qx, qy, qz, qw`` (FLOAT64) are T_submap<-camera; ``index`` (UINT32) is the
tracker's frame count; ``new_submap``, ``mapping`` and ``keyframe`` (UINT8, 0 or 1) are its mapping-schedule
decision; ``chain_start`` (UINT8) marks the first frame of a new submap chain (tracking lost and not
or relocalized: its submap is not linked to the one before by odometry; optional, 0 when absent).
``link_submap`` (INT32, -1: none) and ``link_x .. link_qw`` (FLOAT64) are a place link: where the tracker
registered this frame's camera in an earlier chain's submap (T_link_submap<-camera; optional, -1 when absent),
which the loop closer refines into a loop edge. The mapper follows that
decision instead of running a schedule of its own, so the two sides cannot disagree (a frame the mapper misses
shifts nothing).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import Pose
from sensor_msgs.msg import PointCloud2

from ..mapping_schedule import FrameSchedule
from ..topics import submap_frame, submap_id
from . import ConversionError
from .pointcloud import cloud_to_structured, structured_to_cloud
from .pose import matrix_to_pose, ns_to_stamp, pose_to_matrix, stamp_to_ns

_POSE = ('x', 'y', 'z', 'qx', 'qy', 'qz', 'qw')
_LINK_POSE = tuple('link_' + name for name in _POSE)
_DTYPE = np.dtype([(name, '<f8') for name in _POSE] +
                  [('index', '<u4'), ('new_submap', 'u1'), ('mapping', 'u1'), ('keyframe', 'u1'), ('chain_start', 'u1'),
                   ('link_submap', '<i4')] + [(name, '<f8') for name in _LINK_POSE])
_OPTIONAL = {'chain_start', 'link_submap', *_LINK_POSE}


@dataclass(frozen=True)
class TrackedFrameRecord:
    stamp_ns: int
    submap_id: int
    T_local: np.ndarray          # T_submap<-camera
    schedule: FrameSchedule
    chain_start: bool = False
    link_submap: int = -1        # a place link's submap (-1: none)
    link_T: np.ndarray | None = None     # T_link_submap<-camera


def _pose_values(T: np.ndarray) -> tuple:
    p = matrix_to_pose(T)
    return (p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z,
            p.orientation.w)


def _pose_of(r, names) -> np.ndarray:
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(r[n]) for n in names[:3])
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(r[n]) for n in names[3:])
    return pose_to_matrix(pose)


def record_to_msg(rec: TrackedFrameRecord) -> PointCloud2:
    s = rec.schedule
    arr = np.zeros(1, _DTYPE)
    linked = rec.link_T is not None and rec.link_submap >= 0
    arr[0] = (*_pose_values(rec.T_local), s.index, s.new_submap, s.mapping, s.keyframe, rec.chain_start,
              rec.link_submap if linked else -1, *(_pose_values(rec.link_T) if linked else (0.0,) * 6 + (1.0,)))
    return structured_to_cloud(arr, submap_frame(rec.submap_id), ns_to_stamp(rec.stamp_ns))


def msg_to_record(msg: PointCloud2) -> TrackedFrameRecord:
    """ValueError (ConversionError) for a frame that is no submap's, missing fields, not one point, or a
    non-rigid pose."""
    sid = submap_id(msg.header.frame_id)
    arr = cloud_to_structured(msg)
    missing = set(_DTYPE.names) - _OPTIONAL - set(arr.dtype.names or ())
    if missing or len(arr) != 1:
        raise ConversionError(f'expected one record with fields {list(_DTYPE.names)}, got {len(arr)} '
                              f'with {list(arr.dtype.names or ())}')
    r, names = arr[0], set(arr.dtype.names)
    link_submap = int(r['link_submap']) if {'link_submap', *_LINK_POSE} <= names else -1
    return TrackedFrameRecord(stamp_to_ns(msg.header.stamp), sid, _pose_of(r, _POSE),
                              FrameSchedule(int(r['index']), bool(r['new_submap']), bool(r['mapping']),
                                            bool(r['keyframe'])),
                              bool(r['chain_start']) if 'chain_start' in names else False,
                              link_submap, _pose_of(r, _LINK_POSE) if link_submap >= 0 else None)
