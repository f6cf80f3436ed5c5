"""What a run leaves behind, derived from its recorded output bag: trajectory, map and counts (the scores
against ground truth are evaluation.run_score's)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import topics


def extract_outputs(out: Path) -> dict:
    """Writes trajectory.txt (unless a node saved it) and map.ply from output.mcap; returns metrics."""
    from .bags.bag_io import bag_topics, iter_bag
    from .conversions.pointcloud import cloud_to_xyz_rgb
    from .conversions.pose import path_to_matrices, pose_stamped_to_matrix, stamp_to_sec
    from .evaluation.trajectory_metrics import write_tum_trajectory
    from .output_files import write_point_cloud

    m: dict = {'frames_tracked': 0}
    rec = out / 'output.mcap'
    if not rec.exists():
        return m
    counts = {t: n for t, (_, n) in bag_topics(rec).items()}
    m['frames_tracked'] = counts.get(topics.POSE, 0)
    m['topics_recorded'] = counts
    traj = out / 'trajectory.txt'
    if not traj.exists():
        last_path = None
        poses = []
        for msg in iter_bag(rec, {topics.POSE, topics.PATH}):
            if msg.topic == topics.PATH:
                last_path = msg
            else:
                d = msg.decode()
                poses.append((stamp_to_sec(d.header.stamp), pose_stamped_to_matrix(d)))
        if last_path is not None:   # the final path carries the loop-closure-corrected poses
            stamps, mats = path_to_matrices(last_path.decode())
            later = [(s, T) for s, T in poses if len(stamps) == 0 or s > stamps[-1]]   # the path goes out at most 1 Hz
            write_tum_trajectory(traj, list(stamps) + [s for s, _ in later], list(mats) + [T for _, T in later])
        elif poses:
            write_tum_trajectory(traj, [s for s, _ in poses], [T for _, T in poses])
    maps = [msg for msg in iter_bag(rec, {topics.MAP_CLOUD})]
    if maps and not (out / 'map.ply').exists():
        import open3d as o3d
        xyz, rgb = cloud_to_xyz_rgb(maps[-1].decode())
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.astype(np.float64)))
        if rgb is not None:
            pc.colors = o3d.utility.Vector3dVector(rgb.astype(np.float64) / 255.0)
        write_point_cloud(out / 'map.ply', pc)
    status = {}
    for msg in iter_bag(rec, {topics.LOOP_STATUS}):
        status = {kv.key: kv.value for st in msg.decode().status for kv in st.values}
    for key in ('loops_detected', 'loops_accepted', 'pgo_runs'):
        m[key] = int(status.get(key, 0))
    # submaps started: one global keyframe each (the last submap's cloud may still be mapping at the stop)
    m['submaps'] = counts.get(topics.KEYFRAMES, 0)
    return m
