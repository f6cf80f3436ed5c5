"""loopy-offline: the graph's tracking and mapping sessions driven in one process, without ROS.

The same ``TrackingSession`` and ``MappingSession`` the nodes run, fed in the lockstep order of
``loopy-slam run``: frame j is tracked against the model of the last frame mapped before j - lag
(``lockstep_model_lag``), and every mapped frame's model is handed over as the mapper node publishes it.
Submaps, the mapping schedule, the motion prior and loop closure (``LoopCloserSession``, registrations on
its worker thread as in the node; ``--deterministic`` waits for them at each submap boundary) and the end of
capture (``MappingSession.finalize``: fusion, refinement, renders, mesh) are the product's. It writes what
``loopy-slam run`` writes (trajectory.txt, map.ply, mesh.ply, metrics.json with the same keys, less those only
a DDS run has: nodes_run, nodes_missing, processes, respawns, topics_recorded, and the image-to-pose latency
over the wire, latency_p50_s and latency_p95_s). The SLAM never reads ground
truth: the base (x forward, z up) starts at the identity of map, and the scoring (``evaluation.run_score``)
runs afterwards.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import time
from pathlib import Path

import torch

from loopy_mapper.frame import prepare_frame
from loopy_mapper.mapping_session import MappingSession
from loopy_mapper.rendering import render_frame
from loopy_mapper.torch_device import default_device, resolve_device
from loopy_msgs_py.corrections import dense_corrections
from loopy_msgs_py.evaluation.run_score import finalize_metrics, score_run
from loopy_msgs_py.output_files import write_image
from loopy_msgs_py.slam_config import load_preset
from loopy_msgs_py.tsdf import depth_mm

from .session import TrackingSession


def open_frames(path: str, max_frames: int = 0):
    """Frames of a bag (folder with metadata.yaml or .mcap) or a dataset folder, undistorted, without their GT
    poses."""
    from loopy_msgs_py.evaluation.cli import is_bag
    p = Path(path)
    if is_bag(p):
        from loopy_msgs_py.bags.bag_io import read_bag_frames
        frames, _ = read_bag_frames(p)
    else:
        from loopy_msgs_py.datasets import open_dataset
        frames = open_dataset(p)
    from loopy_msgs_py.undistortion import Undistortion
    undistort = Undistortion()    # as the nodes' RGB-D input does
    n = len(frames) if not max_frames else min(max_frames, len(frames))
    for i in range(n):
        f = frames[i]
        f.gt_pose = None          # the SLAM never sees ground truth
        f.rgb, f.depth, f.intrinsics = undistort(f.rgb, f.depth, f.intrinsics)
        yield f


def run_offline(source: str, out: Path, preset: str = 'cpu', device: str = 'cpu', max_frames: int = 0,
                render_every: int = 50, overrides: dict | None = None, tracking: str | None = None,
                loop_closure: bool = True, deterministic: bool = False, finalize: bool = True, log=print) -> dict:
    cfg = load_preset(preset, overrides, strict=True)
    cfg.device = device
    if tracking:
        cfg.tracking.mode = tracking
    torch.manual_seed(cfg.seed)
    out.mkdir(parents=True, exist_ok=True)
    lag = cfg.tracking.lockstep_model_lag
    tracker = TrackingSession(cfg)
    mapper = MappingSession(cfg)
    closer = None
    if loop_closure:
        from loopy_loop_closer.session import LoopCloserSession
        from loopy_loop_closer.vocabulary import DEFAULT_VOCABULARY, Vocabulary
        closer = LoopCloserSession(cfg.loop, Vocabulary.load(str(DEFAULT_VOCABULARY)))

    def correct(corrections) -> None:
        """The loop closer's corrections to the tracker and the mapper, as the nodes apply them."""
        if corrections is not None:
            dense = dense_corrections(corrections, max(closer.submaps))      # what the node publishes
            tracker.apply_corrections(dense)
            mapper.submaps.apply_corrections(dense_corrections(dense, len(mapper.submaps.submaps) - 1))

    models: dict[int, object] = {}
    kept = {}
    t_map, t0 = 0.0, time.monotonic()
    for k, f in enumerate(open_frames(source, max_frames)):
        stamp = int(round(f.stamp * 1e9))
        need = tracker.last_mapping_stamp(k, lag)
        if need is not None:
            tracker.model = models[need]
        tf = tracker.track(f.rgb, f.depth, f.intrinsics, stamp)
        if tf.lost:
            continue
        ts = time.monotonic()
        info = mapper.add_frame(stamp, f.rgb, f.depth, f.intrinsics, tf.T_local, tf.schedule, tf.submap_id)
        if info is not None:
            sub = mapper.submaps.active
            models[stamp] = tracker.make_model(sub.cloud.state(), mapper.decoders.arrays(), sub.id, stamp)
            for old in sorted(models)[:-lag - 2]:
                del models[old]
            t_map += time.monotonic() - ts
            if mapper.mapped % 10 == 1:
                log(f'frame {k}: submap {info["submap"]}, {info["points"]} points, window {info["window"]}, '
                    f'map loss {info["loss"]:.4f}, {(time.monotonic() - t0) / (k + 1):.2f} s/frame')
        if closer is not None:
            link = (tf.link.submap_id, tf.link.T_submap_cam) if tf.link else None
            closer.add_frame(tf.submap_id, tf.T_local, f.rgb, f.depth, f.intrinsics, tf.chain_start, link)
            correct(closer.poll(wait=deterministic and tf.new_submap))
        if render_every and k % render_every == 0:
            kept[k] = (f, tf.submap_id, tf.T_local)
    if closer is not None:
        correct(closer.finish())
    capture_s = time.monotonic() - t0
    from loopy_msgs_py.evaluation.trajectory_metrics import write_tum_trajectory
    write_tum_trajectory(out / 'trajectory.txt', [x.stamp_ns * 1e-9 for x in tracker.frames], tracker.map_poses())
    (out / 'tracking.csv').write_text('frame,stamp,submap,loss,valid_rays,iterations,track_s,step_m,step_deg,'
                                      'fallback\n' + ''.join(
        f'{x.index},{x.stamp_ns * 1e-9:.6f},{x.submap_id},{x.loss:.6f},{x.valid_rays},{x.iterations},'
        f'{x.track_s:.4f},{x.solver_step[0]:.5f},{x.solver_step[1]:.4f},{x.fallback}\n' for x in tracker.frames))
    if kept:
        write_submap_renders(out / 'renders', kept, mapper, cfg)
    stats, mesh = {}, None
    if finalize and mapper.submaps.submaps:
        t1 = time.monotonic()
        mesh, stats, renders, views = mapper.finalize()
        stats['finalize_s'] = time.monotonic() - t1
        mapper.write_finalize(out / 'mapper', stats, renders, views)
    log(f'saved to {out / "mapper"}: ' + mapper.write_outputs(out / 'mapper', mesh))
    for name in ('map.ply', 'mesh.ply'):
        if (out / 'mapper' / name).exists():
            shutil.copyfile(out / 'mapper' / name, out / name)
    n = len(tracker.frames) + tracker.frames_lost
    wall = time.monotonic() - t0
    # frames come from the bag itself, in order: none is superseded, rejected or unreceived as a live input's may be
    metrics = {'frames_in': n, 'frames_tracked': len(tracker.frames), 'frames_dropped': 0, 'frames_superseded': 0,
               'frames_rejected': 0, 'frames_rejected_by_reason': {}, 'frames_not_received': 0, 'frames_unpaired': 0,
               'wall_s': round(wall, 3),
               'fps': round(n / wall, 3), 'capture_s': round(capture_s, 3), 'capture_fps': round(n / capture_s, 3),
               'submaps': len(mapper.submaps.submaps), **tracker.stats(),
               **({k: closer.status()[k] for k in ('loops_detected', 'loops_accepted', 'pgo_runs')} if closer else
                  {'loops_detected': 0, 'loops_accepted': 0, 'pgo_runs': 0}),
               **finalize_metrics(stats), **score_run(out, Path(source)),
               'points': sum(len(s.cloud) for s in mapper.submaps.submaps), 'mapped': mapper.mapped,
               'map_s_mean': t_map / max(mapper.mapped, 1),
               'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 'preset': preset,
               'device': device}
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    return metrics


def write_submap_renders(renders: Path, kept: dict, mapper: MappingSession, cfg) -> None:
    """--render-every: colour and depth of every kept frame from its own submap, beside the input."""
    renders.mkdir(exist_ok=True)
    for k, (f, sid, T) in kept.items():
        pf = prepare_frame(f.rgb, f.depth, f.intrinsics, cfg.points, cfg.device)
        depth, color, _ = render_frame(mapper.submaps.submaps[sid].cloud, mapper.decoders, pf, T, cfg.render)
        write_image(renders / f'{k:05d}_color.png', color[..., ::-1])
        write_image(renders / f'{k:05d}_depth.png', depth_mm(depth))
        write_image(renders / f'{k:05d}_input.png', f.rgb[..., ::-1])


def run_on_cpus(n: int, argv: list[str]) -> None:
    """Re-execute this command confined to ``n`` CPUs unless it already is. Open3D sizes its thread pool from
    the CPUs a process may use when it is imported, and its parallel sums (ICP, TSDF) run in an order that
    depends on the pool: pinned after the import, two runs of the frame-to-model prior still differed by
    1.5 mm over 40 frames; started pinned, they are equal."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) > n:
        os.sched_setaffinity(0, cpus[:n])
        os.execv(sys.executable, [sys.executable, '-m', 'loopy_tracker.offline', *argv])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='loopy-offline', description=__doc__)
    ap.add_argument('source', help='dataset folder (TUM, Replica, ScanNet) or bag')
    ap.add_argument('--preset', default='cpu')
    ap.add_argument('--out', required=True)
    ap.add_argument('--device', default=default_device())
    ap.add_argument('--max-frames', type=int, default=0)
    ap.add_argument('--render-every', type=int, default=50, help='render every Nth frame (0: none)')
    ap.add_argument('--threads', type=int, default=0,
                    help='torch threads and CPUs (0: leave as is; 1 repeats Open3D\'s sums exactly)')
    ap.add_argument('--tracking', choices=('neural', 'odometry'), default=None,
                    help='the motion prior refined by the solver, or the prior alone (default: the preset\'s)')
    ap.add_argument('--no-loop-closure', action='store_true', help='do not run the loop closer')
    ap.add_argument('--no-finalize', action='store_true', help='skip fusion, refinement and the mesh at the end')
    ap.add_argument('--deterministic', action='store_true',
                    help='wait for the loop closer\'s registrations at each submap boundary, so runs repeat')
    ap.add_argument('--set', nargs='*', default=[], metavar='KEY=VALUE',
                    help='override preset values, e.g. tracking.iters=30 mapping_pixels=3000')
    a = ap.parse_args(argv)
    if a.threads:
        run_on_cpus(a.threads, sys.argv[1:] if argv is None else list(argv))
        torch.set_num_threads(a.threads)
    overrides = dict(kv.split('=', 1) for kv in a.set)
    device, device_error = resolve_device(a.device)
    if device_error:
        print(f'loopy-offline: {device_error}', file=sys.stderr)
    m = run_offline(a.source, Path(a.out), a.preset, device, a.max_frames, a.render_every, overrides=overrides,
                    tracking=a.tracking, loop_closure=not a.no_loop_closure, deterministic=a.deterministic,
                    finalize=not a.no_finalize,
                    log=lambda s: print(s, file=sys.stderr))
    print(json.dumps(m, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
