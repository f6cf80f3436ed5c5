"""/loopy/tracked_frames: each tracked frame as one typed record, with the schedule the tracker decided for it.

A PointCloud2 of one point in the frame ``submap_<id>`` (the submap the frame belongs to; a viewer shows it as
the camera centre): ``x, y, z, qx, qy, qz, qw`` (FLOAT64) are T_submap<-camera; ``index`` (UINT32) is the
tracker's frame count; ``new_submap``, ``mapping`` and ``keyframe`` (UINT8, 0 or 1) are its mapping-schedule
decision; ``chain_start`` (UINT8) marks the first frame of a new submap chain (tracking lost and not
relocalized: its submap is not linked to the one before by odometry; optional, 0 when absent). The mapper follows that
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

_DTYPE = np.dtype([(name, '<f8') for name in ('x', 'y', 'z', 'qx', 'qy', 'qz', 'qw')] +
                  [('index', '<u4'), ('new_submap', 'u1'), ('mapping', 'u1'), ('keyframe', 'u1'), ('chain_start', 'u1')])
_OPTIONAL = {'chain_start'}


@dataclass(frozen=True)
class TrackedFrameRecord:
    stamp_ns: int
    submap_id: int
    T_local: np.ndarray          # T_submap<-camera
    schedule: FrameSchedule
    chain_start: bool = False


def record_to_msg(rec: TrackedFrameRecord) -> PointCloud2:
    p, s = matrix_to_pose(rec.T_local), rec.schedule
    arr = np.zeros(1, _DTYPE)
    arr[0] = (p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z,
              p.orientation.w, s.index, s.new_submap, s.mapping, s.keyframe, rec.chain_start)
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
    r = arr[0]
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = float(r['x']), float(r['y']), float(r['z'])
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (
        float(r['qx']), float(r['qy']), float(r['qz']), float(r['qw']))
    return TrackedFrameRecord(stamp_to_ns(msg.header.stamp), sid, pose_to_matrix(pose),
                              FrameSchedule(int(r['index']), bool(r['new_submap']), bool(r['mapping']),
                                            bool(r['keyframe'])),
                              bool(r['chain_start']) if 'chain_start' in arr.dtype.names else False)
