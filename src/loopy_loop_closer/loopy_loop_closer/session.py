"""The loop closer's state over a stream (ROS-free): per-submap surfaces, the BoW database, asynchronous
registrations and the pose graph. The node feeds it tracked frames and publishes what ``poll`` returns.

When a frame of a new submap arrives, the previous submap is complete: its surface is extracted, its
global keyframe queries the BoW database (top K, above its own s_min, at least ``min_gap`` submaps back),
and the registrations (odometry edge to its predecessor, loop edges to the candidates) go to a worker pool,
so frame callbacks never wait for them. Whenever new edges are in, the pose graph runs again.
"""
from __future__ import annotations

import json
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import open3d as o3d

from loopy_msgs_py.camera_model import Intrinsics
from loopy_msgs_py.output_files import WriteFailures, write_point_cloud, write_text
from loopy_msgs_py.rotation import rotation_angle_deg
from loopy_msgs_py.slam_config import LoopClosureConfig

from .place_recognition import PlaceRecognizer
from .pose_graph import PGOResult, SubmapPoseGraph
from .registration import (Constraint, Surface, coarse_alignment, identity_constraint, prefilter, pull_in,
                           refine_alignment, registrable)
from .submap_surface import SubmapSurface
from .vocabulary import Vocabulary


COARSE_ROTATION_MARGIN_DEG = 10.0   # how far ICP might still turn a RANSAC result (it moves a few degrees)
CHAIN_AGREEMENT_M, CHAIN_AGREEMENT_DEG = 0.1, 5.0   # two loops agree on where a submap chain lies


def _agree(A: np.ndarray, B: np.ndarray) -> bool:
    D = np.linalg.inv(A) @ B
    return bool(np.linalg.norm(D[:3, 3]) < CHAIN_AGREEMENT_M and rotation_angle_deg(D[:3, :3]) < CHAIN_AGREEMENT_DEG)


@dataclass
class SubmapRecord:
    id: int
    keyframe_T: np.ndarray                     # global keyframe pose in the submap's frame
    surface: SubmapSurface | None
    cloud: o3d.geometry.PointCloud | None = None   # extracted when complete
    features: Surface | None = None                # FPFH etc., made by the first registration that needs them
    chain_start: bool = False                      # a new chain: no odometry edge to its predecessor
    links: dict = field(default_factory=dict)      # the tracker's place links: target submap -> T_st


@dataclass
class Stats:
    loops_detected: int = 0                    # BoW candidates that passed s_min and the gap
    loops_registered: int = 0                  # candidates whose registration was not degenerate
    loops_implausible: int = 0                 # rotated beyond max_rotation_deg (by RANSAC already, or after ICP)
    loops_accepted: int = 0                    # loop edges kept by the prefilter and the line process
    links_received: int = 0                    # the tracker's place links (one per submap pair)
    links_registered: int = 0                  # of them, refined by ICP to near where the tracker put them
    pgo_runs: int = 0
    registration_s: list = field(default_factory=list)
    pgo_s: list = field(default_factory=list)


class LoopCloserSession:
    def __init__(self, cfg: LoopClosureConfig, vocabulary: Vocabulary, state_dir: Path | None = None,
                 writes: WriteFailures | None = None):
        self.cfg = cfg
        self.writes = writes or WriteFailures()    # a state write that fails is reported, and the session goes on
        self.places = PlaceRecognizer(vocabulary, cfg.top_k, cfg.min_gap)
        self.graph = SubmapPoseGraph(cfg.l_min, cfg.loop_lambda, cfg.registration.icp_distance)
        self.submaps: dict[int, SubmapRecord] = {}
        self.active: int | None = None
        self.pool = ThreadPoolExecutor(max(cfg.workers, 1), thread_name_prefix='registration')
        self.pending: list[Future] = []
        self.dirty = False
        self.stats = Stats()
        self.result: PGOResult | None = None
        self.corrections: dict[int, np.ndarray] = {}
        self.loop_pairs: set[tuple[int, int]] = set()
        self.linked_pairs: set[tuple[int, int]] = set()  # loops from place links that ICP confirmed
        self.state_dir = state_dir
        if state_dir is not None:
            self._load_state()

    # --- frames ------------------------------------------------------------------------------------------
    def add_frame(self, submap_id: int, T_local: np.ndarray, rgb: np.ndarray, depth: np.ndarray,
                  intr: Intrinsics, chain_start: bool = False, link: tuple[int, np.ndarray] | None = None) -> None:
        """``chain_start``: the frame starts a new submap chain (tracking was lost), so its submap has no
        odometry edge to the one before, only the weak chaining of the pose graph. ``link``: (submap, T_submap<-
        camera), where the tracker registered this frame in an earlier chain's submap; it becomes a loop edge
        when this submap is complete."""
        if submap_id in self.submaps and self.submaps[submap_id].surface is None:
            return                                  # restored from disk as complete
        if self.active is None or submap_id > self.active:
            if self.active is not None:
                self.complete(self.active)
            self.active = submap_id
            self.submaps[submap_id] = SubmapRecord(submap_id, T_local.copy(),
                                                   SubmapSurface(self.cfg.voxel_size, self.cfg.truncation),
                                                   chain_start=chain_start)
            self.places.add_keyframe(submap_id, rgb)
        elif submap_id < self.active:
            return                                  # a late frame of a completed submap
        else:
            self.places.observe_frame(submap_id, rgb)
        rec = self.submaps[submap_id]
        if link is not None and link[0] in self.submaps and link[0] != submap_id and link[0] not in rec.links:
            rec.links[link[0]] = link[1] @ np.linalg.inv(T_local)
            self.stats.links_received += 1
        rec.surface.integrate(depth, intr, T_local)

    def complete(self, sid: int) -> None:
        """Submap ``sid`` will get no more frames: extract its surface and queue its registrations."""
        rec = self.submaps[sid]
        if rec.surface is None:
            return
        rec.cloud = rec.surface.point_cloud()
        rec.surface = None                          # the TSDF is no longer needed
        self.writes.attempt(f'the loop-closure state in {self.state_dir}', self._save_submap, rec)
        prev = self.submaps.get(sid - 1)
        if prev is not None and prev.cloud is not None and not rec.chain_start:
            self.pending.append(self.pool.submit(self._register, sid, sid - 1, 'odometry'))
        for target, T_st in rec.links.items():
            if self.submaps[target].cloud is not None and (sid, target) not in self.loop_pairs:
                self.loop_pairs.add((sid, target))
                self.pending.append(self.pool.submit(self._register, sid, target, 'link', T_st))
        for cand in self.places.query(sid):
            if (sid, cand.match) in self.loop_pairs or self.submaps.get(cand.match) is None:
                continue
            self.loop_pairs.add((sid, cand.match))
            self.stats.loops_detected += 1
            self.pending.append(self.pool.submit(self._register, sid, cand.match, 'loop'))

    def _surface(self, sid: int) -> Surface:
        rec = self.submaps[sid]
        if rec.features is None:          # two workers may both compute it; either result serves
            rec.features = Surface.of(rec.cloud, self.cfg.registration.voxel, self.cfg.registration.icp_voxel)
        return rec.features

    def _register(self, source: int, target: int, kind: str, hint: np.ndarray | None = None):
        """One edge. An odometry edge is the paper's identity constraint, weighted at the identity (no
        registration). A loop whose RANSAC rotation already disagrees with the current estimate by more than
        max_rotation_deg + COARSE_ROTATION_MARGIN_DEG skips ICP (most of the cost): ICP refines locally and
        would not bring it back, and poll() would reject it as implausible anyway. A place link (``hint``)
        starts ICP from the tracker's pose instead of RANSAC, and is kept only if ICP stays near it."""
        t0 = time.monotonic()
        cfg = self.cfg.registration
        if kind == 'odometry':
            return kind, identity_constraint(self.submaps[source].cloud, self.submaps[target].cloud, source, target,
                                             cfg), time.monotonic() - t0
        src, tgt = registrable(self._surface(source), cfg), registrable(self._surface(target), cfg)
        c = None
        if src is not None and tgt is not None and hint is not None:
            c = refine_alignment(src, tgt, source, target, pull_in(src, tgt, hint, cfg), cfg)
            if c is not None and not _agree(c.transformation, hint):
                c = None
        elif src is not None and tgt is not None:
            start = coarse_alignment(src, tgt, cfg)
            if kind == 'loop' and self.rotation_disagreement(source, target, start) > \
                    self.cfg.max_rotation_deg + COARSE_ROTATION_MARGIN_DEG:
                return 'implausible', None, time.monotonic() - t0
            c = refine_alignment(src, tgt, source, target, start, cfg)
        return kind, c, time.monotonic() - t0

    # --- results -----------------------------------------------------------------------------------------
    def poll(self, wait: bool = False) -> dict[int, np.ndarray] | None:
        """Collect finished registrations; run the pose graph if new edges came in. New corrections or None."""
        done = [f for f in self.pending if wait or f.done()]
        for f in done:
            self.pending.remove(f)
            kind, c, seconds = f.result()
            self.stats.registration_s.append(seconds)
            if kind == 'implausible':
                self.stats.loops_implausible += 1
                continue
            if c is None:
                continue
            if kind == 'odometry':
                self.graph.add_odometry(c)
            elif kind == 'link':
                self.stats.links_registered += 1
                self.linked_pairs.add((c.source, c.target))
                self.graph.add_loop(c)
            elif self.rotation_disagreement(c.source, c.target, c.transformation) > self.cfg.max_rotation_deg:
                self.stats.loops_implausible += 1
                continue
            else:
                self.stats.loops_registered += 1
                self.graph.add_loop(c)
            self.writes.attempt(f'the loop-closure state in {self.state_dir}', self._save_constraint, kind, c)
            self.dirty = True
        if not self.dirty or not self.graph.loops:
            return None
        self.dirty = False
        return self.optimize()

    def chain(self, sid: int) -> int:
        """Which submap chain ``sid`` belongs to: submaps linked by odometry (0 until a tracking loss)."""
        return sum(1 for k, rec in list(self.submaps.items()) if rec.chain_start and k <= sid)

    def rotation_disagreement(self, source: int, target: int, T_st: np.ndarray) -> float:
        """Degrees between a registered T_st and the one the current corrections predict, C_t^-1 C_s; 0 across
        two chains no loop has joined yet (nothing predicts their relative pose)."""
        if self.chain(source) != self.chain(target) and not self._joined(source, target):
            return 0.0
        eye = np.eye(4)
        corrections = self.corrections                 # one read: the main thread may swap it meanwhile
        predicted = np.linalg.inv(corrections.get(target, eye)) @ corrections.get(source, eye)
        R = predicted[:3, :3].T @ T_st[:3, :3]
        return rotation_angle_deg(R)

    def _chain_placement(self, loops: list[Constraint]) -> dict[int, np.ndarray]:
        """Start poses for the pose graph: each later submap chain moved as a whole to where its loops to an
        earlier chain put it, so that they hold at the start. From the identity, a chain that starts wherever
        tracking was lost disagrees with the loops that join it by metres, and the line process would prune
        them. Nothing predicts such a loop, so one alone is not trusted (on the kidnapped bundled bag the only
        one was a mis-registration, turned 164 degrees): the placement needs a second loop, between other
        submaps, that agrees with it (CHAIN_AGREEMENT_M, CHAIN_AGREEMENT_DEG), or a place link (two methods
        that agree: the tracker's PnP and ICP from it); of those, the best placed by fitness. Chain 0 and chains
        without it start at the identity."""
        chain = {sid: self.chain(sid) for sid in self.graph.nodes()}
        placed: dict[int, np.ndarray] = {0: np.eye(4)}
        for j in sorted(set(chain.values()) - {0}):
            offers = []                              # (fitness, the placement one loop implies, its submap pair)
            for c in loops:
                a, b = chain.get(c.source), chain.get(c.target)
                if a == j and b in placed and b != j:         # C_s = C_t T_st, chain j at the identity so far
                    offers.append((c.fitness, placed[b] @ c.transformation, (c.source, c.target)))
                elif b == j and a in placed and a != j:
                    offers.append((c.fitness, placed[a] @ np.linalg.inv(c.transformation), (c.source, c.target)))
            agreed = [o for o in offers if o[2] in self.linked_pairs or
                      any(set(p[2]) != set(o[2]) and _agree(o[1], p[1]) for p in offers)]
            if agreed:
                placed[j] = max(agreed, key=lambda o: o[0])[1]
        return {sid: placed[c] for sid, c in chain.items() if c in placed and c}

    def _joined(self, a: int, b: int) -> bool:
        """An accepted loop links the chains of submaps ``a`` and ``b``."""
        chains = {self.chain(a), self.chain(b)}
        accepted = self.result.accepted if self.result is not None else []
        return any({self.chain(c.source), self.chain(c.target)} == chains for c in accepted)

    def optimize(self) -> dict[int, np.ndarray]:
        loops = self.graph.loops
        if self.cfg.prefilter:
            loops = prefilter(loops, self.cfg.sigma_min, self.cfg.f_min)
        t0 = time.monotonic()
        self.result = self.graph.optimize(loops, self._chain_placement(loops))
        self.stats.pgo_s.append(time.monotonic() - t0)
        self.stats.pgo_runs += 1
        self.stats.loops_accepted = len(self.result.accepted)
        self.corrections = self.result.corrections
        self.writes.attempt(f'the loop-closure state in {self.state_dir}', self._save_corrections)
        return self.corrections

    def optimize_now(self) -> dict[int, np.ndarray] | None:
        """On demand (the node's ~/optimize): every queued registration in, then the pose graph once more;
        None while there is no loop edge to optimise."""
        new = self.poll(wait=True)
        if new is None and self.graph.loops:
            new = self.optimize()
        return new

    def finish(self) -> dict[int, np.ndarray] | None:
        """End of capture: complete the active submap, wait for its registrations, optimise once more."""
        if self.active is not None:
            self.complete(self.active)
        result = self.poll(wait=True)
        self.pool.shutdown(wait=True)
        return result

    def status(self) -> dict:
        s = asdict(self.stats)
        s['registration_s'] = round(float(np.mean(s['registration_s'])), 3) if s['registration_s'] else 0.0
        s['pgo_s'] = round(float(np.mean(s['pgo_s'])), 4) if s['pgo_s'] else 0.0
        s.update(submaps=len(self.submaps), pending_registrations=len(self.pending))
        return s

    # --- on-disk state (restart) -------------------------------------------------------------------------
    def _save_submap(self, rec: SubmapRecord) -> None:
        if self.state_dir is None:
            return
        d = self.state_dir / f'submap_{rec.id:03d}'
        d.mkdir(parents=True, exist_ok=True)
        write_point_cloud(d / 'surface.ply', rec.cloud)
        entry = self.places.entries[rec.id]
        words = np.array(list(entry.bow.keys()), np.int64)
        np.savez(d / 'keyframe.npz', keyframe_T=rec.keyframe_T, s_min=entry.s_min, words=words,
                 values=np.array([entry.bow[int(w)] for w in words], np.float64), chain_start=rec.chain_start)

    def _save_constraint(self, kind: str, c: Constraint) -> None:
        if self.state_dir is None:
            return
        self.state_dir.mkdir(parents=True, exist_ok=True)
        np.savez(self.state_dir / f'{kind}_{c.source:03d}_{c.target:03d}.npz', source=c.source, target=c.target,
                 transformation=c.transformation, information=c.information, fitness=c.fitness, rmse=c.rmse)
        write_text(self.state_dir / 'stats.json', json.dumps(self.status()) + '\n')

    def _save_corrections(self) -> None:
        """corrections.json: T_map<-submap per submap id after the last pose-graph run (a stop keeps them)."""
        if self.state_dir is None:
            return
        self.state_dir.mkdir(parents=True, exist_ok=True)
        write_text(self.state_dir / 'corrections.json',
                   json.dumps({str(k): np.asarray(T).tolist() for k, T in sorted(self.corrections.items())}))

    def _load_state(self) -> None:
        """Rebuild from what an earlier run of this node saved: completed submaps, BoW entries, edges."""
        from .place_recognition import PlaceEntry
        if not self.state_dir.exists():
            return
        for d in sorted(self.state_dir.glob('submap_*')):
            sid = int(d.name.split('_')[1])
            with np.load(d / 'keyframe.npz', allow_pickle=False) as z:
                bow = {int(w): float(v) for w, v in zip(z['words'], z['values'])}
                self.places.entries[sid] = PlaceEntry(sid, bow, float(z['s_min']))
                T = z['keyframe_T']
                chain_start = bool(z['chain_start']) if 'chain_start' in z.files else False
            self.submaps[sid] = SubmapRecord(sid, T, None, o3d.io.read_point_cloud(str(d / 'surface.ply')),
                                             chain_start=chain_start)
        for f in sorted(self.state_dir.glob('*_*_*.npz')):
            kind = f.name.split('_')[0]
            with np.load(f, allow_pickle=False) as z:
                c = Constraint(int(z['source']), int(z['target']), z['transformation'], z['information'],
                               float(z['fitness']), float(z['rmse']))
            if kind == 'odometry':
                self.graph.add_odometry(c)
            else:
                self.graph.add_loop(c)
                self.loop_pairs.add((c.source, c.target))
                if kind == 'link':
                    self.linked_pairs.add((c.source, c.target))
        stats = self.state_dir / 'stats.json'
        if stats.exists():
            s = json.loads(stats.read_text())
            self.stats.loops_detected = s.get('loops_detected', 0)
            self.stats.loops_registered = s.get('loops_registered', 0)
            self.stats.pgo_runs = s.get('pgo_runs', 0)
        if self.submaps:
            self.active = max(self.submaps)
        self.dirty = bool(self.graph.loops)
