"""loopy-slam: runs the whole graph on a bag as separate processes (our stand-in for ros2 launch).

``loopy-slam run --bag BAG --preset cpu --out DIR`` starts the recorder, the tracker, mapper and loop
closer nodes that are installed, and the bag player (lockstep by default when a tracker acknowledges
frames), all on one ROS_DOMAIN_ID; on completion or Ctrl-C it stops them in order (nodes save first, the
recorder last) and writes DIR/output.mcap, DIR/trajectory.txt, DIR/map.ply and DIR/metrics.json.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import topics
from .presets import preset_file
from .process_env import ros_environment

GRAPH_NODES = [  # (package, executable, role)
    ('loopy_tracker', 'tracker_node', 'tracker'),
    ('loopy_mapper', 'mapper_node', 'mapper'),
    ('loopy_loop_closer', 'loop_closer_node', 'loop closer'),
]
RESPAWN = {'tracker_node', 'mapper_node', 'loop_closer_node'}   # they resume from their checkpoints on restart
# what a node resumes from: an earlier run's would come back into this one
CHECKPOINTS = ('tracker/checkpoint', 'mapper/checkpoint', 'loop_closer')
CAMERA_TOPICS = sorted({*topics.camera_topics('raw'), *topics.camera_topics('compressed'), topics.CLOCK})


def find_executable(name: str) -> str | None:
    """The console script next to this interpreter (the venv), else on PATH."""
    local = Path(sys.executable).parent / name
    return str(local) if local.exists() else shutil.which(name)


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log: Path
    cmd: list
    cpus: set | None = None
    nice: int = 0
    respawns: int = 0


class ProcessGroup:
    def __init__(self, env: dict, log_dir: Path):
        self.env, self.log_dir, self.children = env, log_dir, []
        self.peak_rss_mb: dict[str, float] = {}

    def sample_memory(self) -> None:
        """Peak resident memory of each running child (VmHWM), kept for metrics.json."""
        for c in self.children:
            try:
                for line in Path(f'/proc/{c.proc.pid}/status').read_text().splitlines():
                    if line.startswith('VmHWM:'):
                        mb = int(line.split()[1]) / 1024
                        self.peak_rss_mb[c.name] = round(max(mb, self.peak_rss_mb.get(c.name, 0.0)), 1)
            except (OSError, ValueError):
                pass

    def start(self, name: str, cmd: list[str], cpus: set | None = None, nice: int = 0) -> Child:
        log = self.log_dir / f'{name}.log'
        child = Child(name, self._spawn(log, cmd, 'w', cpus, nice), log, cmd, cpus, nice)
        self.children.append(child)
        self._write_pids()
        return child

    def respawn(self, child: Child) -> None:
        """Start a node again after it died (its log continues); nodes that keep state on disk resume."""
        child.respawns += 1
        child.proc = self._spawn(child.log, child.cmd, 'a', child.cpus, child.nice)
        self._write_pids()

    def _spawn(self, log: Path, cmd: list[str], mode: str, cpus: set | None = None, nice: int = 0) -> subprocess.Popen:
        """``cpus`` confines the process before it starts, so the thread pools it creates fit them; ``nice``
        lowers its CPU priority (a background node yields the cores to the tracker)."""
        fh = open(log, mode)

        def before_exec() -> None:
            if cpus:
                os.sched_setaffinity(0, cpus)
            if nice:
                os.nice(nice)
        return subprocess.Popen(cmd, env=self.env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True,
                                preexec_fn=before_exec if cpus or nice else None)

    def _write_pids(self) -> None:
        (self.log_dir / 'pids.json').write_text(json.dumps({c.name: c.proc.pid for c in self.children}) + '\n')

    def stop(self, child: Child, timeout: float) -> int:
        if child.proc.poll() is None:
            self.sample_memory()       # the high-water mark so far, the end of capture's (finalize) included
            child.proc.send_signal(signal.SIGINT)
            try:
                child.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                print(f'loopy-slam: {child.name} did not stop within {timeout:.0f} s; killing it', file=sys.stderr)
                child.proc.kill()
                child.proc.wait()
        return child.proc.returncode


def _tail(path: Path, n: int = 5) -> str:
    lines = path.read_text(errors='replace').splitlines() if path.exists() else []
    return '\n'.join('    ' + line for line in lines[-n:])


def run(a) -> int:
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    bag = Path(a.bag).resolve()
    if not bag.exists():
        raise SystemExit(f'bag {bag} does not exist')
    for stale in ('output.mcap', 'trajectory.txt', 'map.ply', 'mesh.ply', 'metrics.json'):
        (out / stale).unlink(missing_ok=True)
    for stale in CHECKPOINTS:
        shutil.rmtree(out / stale, ignore_errors=True)
    log_dir = out / 'logs'
    log_dir.mkdir(exist_ok=True)
    domain = a.domain_id if a.domain_id is not None else int(os.environ.get('ROS_DOMAIN_ID', 0))
    env = ros_environment(domain, log_dir / 'ros')
    try:
        preset = preset_file(a.preset)
    except ValueError as exc:
        raise SystemExit(str(exc))
    ros_args = ['--ros-args', '--params-file', str(preset), '-p', 'use_sim_time:=true']

    wanted = [n for n in GRAPH_NODES if not (a.no_loop_closure and n[1] == 'loop_closer_node')]
    present = [(pkg, exe, role, find_executable(exe)) for pkg, exe, role in wanted]
    missing = [(pkg, exe, role) for pkg, exe, role, path in present if path is None]
    present = [p for p in present if p[3] is not None]
    print(f'loopy-slam: bag {bag}, preset {preset.stem}, ROS_DOMAIN_ID {domain}, output {out}')
    if missing:
        print('loopy-slam: NOT INSTALLED YET, so not run: ' +
              ', '.join(f'{exe} ({pkg}, the {role})' for pkg, exe, role in missing))
    has_tracker = any(exe == 'tracker_node' for _, exe, _, _ in present)
    lockstep = has_tracker and a.rate is None

    group = ProcessGroup(env, log_dir)
    allowed = sorted(os.sched_getaffinity(0))
    # live, the camera does not wait: the tracker has a CPU of its own, the mapper, the loop closer and the
    # recorder share the rest, below it (docs/deviations.md 35)
    background = {} if lockstep else {'cpus': set(allowed[1:]) or None, 'nice': a.background_nice}
    t0 = time.monotonic()
    rc = 0
    finalized = None
    capture_s = None
    try:
        group.start('recorder', [find_executable('bag_recorder_node'), '--ros-args',
                                            '-p', f'output:={out / "output.mcap"}',
                                            '-p', f'exclude:={json.dumps(CAMERA_TOPICS)}'], **background)
        if a.foxglove is not None:
            group.start('foxglove_bridge', [find_executable('foxglove_bridge_node'), '--ros-args',
                                            '-p', f'port:={a.foxglove}'])
        nodes = []
        for pkg, exe, role, path in present:
            # the player publishes reliably, and the inputs match it so that a replay loses no frame, except a
            # live tracker's: it keeps its camera QoS (best effort, the newest 5), as behind a camera driver, and
            # tracks the newest frame (reliable keep-all made it work through a backlog in order: at --rate 1
            # it tracked the bag's first 60 frames and was 18 s behind when the bag ended); the mapper and the
            # loop closer need the images of the frames it tracked, whenever they come
            extra = ['-p', f'output_dir:={out}', '-p', f'image_transport:={a.image_transport}']
            if lockstep or exe != 'tracker_node':
                extra += ['-p', 'input_qos:=reliable']
            placement = background
            if exe == 'tracker_node':
                extra += ['-p', f'lockstep:={str(lockstep).lower()}']
                if a.tracking:
                    extra += ['-p', f'tracking_mode:={a.tracking}']
                # Open3D's odometry sums in parallel (TBB, one thread per allowed CPU) in a run-dependent
                # order; on one CPU the sums, and so a lockstep run, repeat exactly (live: the CPU is its own)
                placement = {'cpus': {allowed[0]}}
            nodes.append(group.start(exe, [path, *ros_args, *extra], **placement))
        waits = [f'{topics.GROUND_TRUTH_POSE}=1']
        if present:
            # every node reads all three camera topics, and each topic's readers match on their own: waiting for
            # the colour readers alone once let frame 0's camera_info go out before the mapper's reader matched,
            # and the run stalled for the player's 120 s ack timeout (reliable, volatile: nothing is re-sent)
            waits += [f'{t}={len(present)}' for t in topics.camera_topics(a.image_transport)]
        if has_tracker:    # the recorder, mapper and loop closer must hear the first frame's messages
            readers = 1 + sum(exe in ('mapper_node', 'loop_closer_node') for _, exe, _, _ in present)
            waits += [f'{topics.POSE}=1', f'{topics.KEYFRAMES}=1', f'{topics.TRACKED_FRAMES}={readers}']
        player = group.start('player', [find_executable('bag_player_node'), '--ros-args',
                                        '-p', f'bag:={bag}', '-p', f'rate:={a.rate or 0.0}',
                                        '-p', f'start_offset:={float(a.start_offset)}',
                                        '-p', f'duration:={float(a.duration)}',
                                        '-p', f'lockstep:={str(lockstep).lower()}',
                                        '-p', f'decompress:={str(a.image_transport == "raw").lower()}',
                                        '-p', f'wait_for:={json.dumps(waits)}',
                                        '-p', 'progress_every:=30',
                                        '-p', f'summary_path:={out / "player_summary.json"}'])
        print(f'loopy-slam: started {", ".join(c.name for c in group.children)} as separate processes '
              f'({"lockstep" if lockstep else f"rate {a.rate or 0.0:g} (0 = max)"})')
        shown = 0
        while player.proc.poll() is None:
            time.sleep(0.5)
            group.sample_memory()
            lines = player.log.read_text(errors='replace').splitlines()
            for line in lines[shown:]:
                if 'frame ' in line or 'finished' in line:
                    print('  ' + line.split('] ', 2)[-1])
            shown = len(lines)
            for c in nodes:
                if c.proc.poll() is None:
                    continue
                if c.name in RESPAWN and c.respawns < a.max_respawns:
                    print(f'loopy-slam: {c.name} exited with code {c.proc.returncode}; restarting it '
                          f'({c.respawns + 1}/{a.max_respawns}); the rest of the graph keeps running')
                    group.respawn(c)
                    continue
                raise RuntimeError(f'{c.name} exited with code {c.proc.returncode}:\n{_tail(c.log)}')
        capture_s = time.monotonic() - t0
        if player.proc.returncode != 0:
            raise RuntimeError(f'player exited with code {player.proc.returncode}:\n{_tail(player.log)}')
    except KeyboardInterrupt:
        print('loopy-slam: interrupted; stopping the graph', file=sys.stderr)
        rc = 130
    except RuntimeError as exc:
        print(f'loopy-slam: {exc}', file=sys.stderr)
        rc = 1
    finally:
        group.sample_memory()
        # downstream first: the loop closer's final corrections reach the mapper and tracker, which are still
        # running and republish the corrected map and path; the recorder, last, keeps all of it
        order = ['player', 'loop_closer_node', 'mapper_node', 'tracker_node']
        for name in order:
            if name == 'mapper_node' and rc == 0 and not a.no_finalize and \
                    any(c.name == name and c.proc.poll() is None for c in group.children):
                finalized = finalize_map(env, domain, a.finalize_timeout)
            for c in group.children:
                if c.name == name and c.proc.poll() is None:
                    group.stop(c, a.stop_timeout)
                    if name != 'player':
                        time.sleep(a.settle)
        for c in group.children:
            if c.name not in order:
                group.stop(c, a.stop_timeout)
    wall = time.monotonic() - t0
    from .evaluation.run_score import finalize_metrics, score_run
    metrics = collect_metrics(out, wall, [exe for _, exe, _, _ in present], [exe for _, exe, _ in missing])
    if capture_s is not None:     # start to the end of the replay: the frames/s a camera would see
        metrics['capture_s'] = round(capture_s, 3)
        metrics['capture_fps'] = round(metrics['frames_tracked'] / capture_s, 3) if capture_s > 0 else 0.0
    if finalized is not None:
        metrics.update(finalize_metrics(finalized))
        if (out / 'mapper' / 'mesh.ply').exists():
            shutil.copyfile(out / 'mapper' / 'mesh.ply', out / 'mesh.ply')
    metrics.update(score_run(out, bag))
    metrics['processes'] = {c.name: c.proc.pid for c in group.children}
    metrics['respawns'] = {c.name: c.respawns for c in group.children if c.respawns}
    metrics['peak_rss_mb'] = group.peak_rss_mb
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    print(json.dumps(metrics, indent=2))
    return rc


def finalize_map(env: dict, domain: int, timeout: float) -> dict | None:
    """Calls the mapper's ~/finalize (std_srvs/Trigger) and returns its figures, or None if it failed."""
    os.environ.update(env)
    import rclpy
    from std_srvs.srv import Trigger
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('loopy_slam_launcher', context=ctx)
    try:
        client = node.create_client(Trigger, '/mapper/finalize')
        if not client.wait_for_service(timeout_sec=30.0):
            print('loopy-slam: /mapper/finalize is not available; no mesh', file=sys.stderr)
            return None
        print('loopy-slam: bag done; finalizing the map (fusion, refinement, mesh)')
        t0 = time.monotonic()
        future = client.call_async(Trigger.Request())
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        ex.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done() or not future.result().success:
            why = future.result().message if future.done() else f'no answer within {timeout:.0f} s'
            print(f'loopy-slam: finalize failed: {why}', file=sys.stderr)
            return None
        stats = json.loads(future.result().message)
        stats['finalize_s'] = time.monotonic() - t0
        return stats
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def pose_latency(published_at: list, posed_at: list) -> dict:
    """Image-to-pose latency: from the player sending a frame's images to the tracker sending its pose (wall
    clock, both on this machine), over the frames that got one; dropped and lost frames have none."""
    sent = {int(s): t for s, t in published_at}
    lat = [t - sent[int(s)] for s, t in posed_at if int(s) in sent]
    if not lat:
        return {}
    p50, p95 = np.percentile(lat, [50, 95])
    return {'latency_p50_s': round(float(p50), 4), 'latency_p95_s': round(float(p95), 4)}


def collect_metrics(out: Path, wall_s: float, ran: list[str], missing: list[str]) -> dict:
    """metrics.json from what the run left: the player summary, output.mcap and the saved files."""
    from .outputs import extract_outputs
    summary_file = out / 'player_summary.json'
    summary = json.loads(summary_file.read_text()) if summary_file.exists() else {}
    m = {'frames_in': summary.get('frames_published', 0), 'wall_s': round(wall_s, 3),
         'nodes_run': ran, 'nodes_missing': missing}
    m.update(extract_outputs(out))
    stats = out / 'tracker' / 'tracking_stats.json'
    if stats.exists():        # frames_fallback, track_iters_mean, track_s_mean, tracking_mode
        m.update(json.loads(stats.read_text()))
    m['fps'] = round(m['frames_tracked'] / wall_s, 3) if wall_s > 0 else 0.0
    posed = out / 'tracker' / 'posed_at.json'
    if posed.exists():
        m.update(pose_latency(summary.get('published_at', []), json.loads(posed.read_text())))
    # live mode keeps the newest frame only; rejected frames are counted apart (frames_rejected_by_reason), and so
    # are frames tracking lost (frames_lost: no pose, relocalization tried)
    m['frames_dropped'] = max(m['frames_in'] - m['frames_tracked'] - m.get('frames_rejected', 0)
                              - m.get('frames_lost', 0), 0)
    return m


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='loopy-slam', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest='cmd', required=True)
    r = sub.add_parser('run', help='run the graph on a bag')
    r.add_argument('--bag', required=True, help='input bag (folder or .mcap)')
    r.add_argument('--preset', default='cpu', help='replica, tum, scannet, cpu, or a YAML params file')
    r.add_argument('--out', required=True, help='output folder')
    r.add_argument('--rate', type=float, default=None,
                   help='replay in real time scaled by R, like a live camera (default: lockstep)')
    r.add_argument('--start-offset', type=float, default=0.0, help='skip this many seconds of the bag')
    r.add_argument('--duration', type=float, default=0.0, help='replay only this many seconds (0: to the end)')
    r.add_argument('--image-transport', choices=('raw', 'compressed'), default='raw',
                   help="compressed: the bag's compressed images go to the nodes as recorded (image_transport "
                        "'compressed'); raw: the player decompresses them")
    r.add_argument('--no-loop-closure', action='store_true', help='do not start the loop closer')
    r.add_argument('--tracking', choices=('neural', 'odometry'), default=None,
                   help="tracker_node's tracking_mode: the motion prior refined by the solver, or the prior alone "
                        '(default: the preset\'s)')
    r.add_argument('--domain-id', type=int, default=None, help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or 0)')
    r.add_argument('--foxglove', type=int, nargs='?', const=8765, default=None, metavar='PORT',
                   help='also serve the live output to the Foxglove app on ws://127.0.0.1:PORT (default 8765)')
    r.add_argument('--no-finalize', action='store_true', help='skip fusion, refinement and the mesh at the end')
    r.add_argument('--finalize-timeout', type=float, default=1800.0, help='seconds the mapper may take to finalize')
    r.add_argument('--background-nice', type=int, default=10,
                   help='live (--rate): the mapper, loop closer and recorder run at this nice level on the CPUs '
                        'the tracker leaves (0: the tracker\'s priority)')
    r.add_argument('--max-respawns', type=int, default=3, help='restarts allowed per node (each resumes from its checkpoint)')
    r.add_argument('--settle', type=float, default=2.0,
                   help='seconds between stopping one node and the next, for their last messages to land')
    r.add_argument('--stop-timeout', type=float, default=900.0, help='seconds a node may take to save on exit')
    a = ap.parse_args(argv)
    # Ctrl-C / SIGINT stops the graph even when the launcher was started with SIGINT ignored (a background job
    # of a non-interactive shell inherits SIG_IGN, and Python then keeps it); SIGTERM (kill, systemd, docker
    # stop) stops it the same way, each node saving what it holds
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    return run(a)


if __name__ == '__main__':
    sys.exit(main())
