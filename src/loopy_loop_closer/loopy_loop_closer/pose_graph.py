"""Robust pose graph optimization over submap corrections (paper Eq. 5, Choi et al. 2015).

Nodes are the corrections T_s (submap frame -> map), initialised to the identity at every run (a submap chain
started after a tracking loss starts where two agreeing loops put it, see LoopCloserSession); odometry
edges are identity constraints between consecutive submaps (a new submap starts in its predecessor's
frame); loop edges are registrations T_st. Open3D's global optimization (Levenberg-Marquardt with a line
process) runs both stages of the paper: loops whose line-process weight falls below l_min are pruned
(edge_prune_threshold), then the graph is optimised again.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from .registration import Constraint

REG = o3d.pipelines.registration


@dataclass
class PGOResult:
    corrections: dict[int, np.ndarray]
    accepted: list[Constraint]
    rejected: list[Constraint]


@dataclass
class SubmapPoseGraph:
    l_min: float = 0.25                  # edge_prune_threshold
    loop_lambda: float = 5.0             # preference_loop_closure
    max_correspondence_distance: float = 0.05
    odometry: dict[int, Constraint] = field(default_factory=dict)   # keyed by the later submap id
    loops: list[Constraint] = field(default_factory=list)

    def add_odometry(self, c: Constraint) -> None:
        self.odometry[max(c.source, c.target)] = c

    def add_loop(self, c: Constraint) -> None:
        self.loops = [x for x in self.loops if (x.source, x.target) != (c.source, c.target)] + [c]

    def nodes(self) -> list[int]:
        # an edge's both ends: a chain's first submap (no odometry edge of its own) is the target of the next's
        ids = {0} | set(self.odometry) | {c.source for c in self.odometry.values()} | \
            {c.target for c in self.odometry.values()}
        ids |= {c.source for c in self.loops} | {c.target for c in self.loops}
        return sorted(ids)

    def optimize(self, loops: list[Constraint] | None = None,
                 initial: dict[int, np.ndarray] | None = None) -> PGOResult:
        """``initial``: start poses of some nodes (the identity for the others)."""
        loops = self.loops if loops is None else loops
        ids = self.nodes()
        index = {sid: k for k, sid in enumerate(ids)}
        g = REG.PoseGraph()
        for sid in ids:
            g.nodes.append(REG.PoseGraphNode((initial or {}).get(sid, np.eye(4))))
        for sid in ids[1:]:
            c = self.odometry.get(sid)
            # a missing surface (no overlap) still chains the submaps, weakly
            info = c.information if c is not None else np.eye(6) * 1e-3
            prev = ids[ids.index(sid) - 1]
            g.edges.append(REG.PoseGraphEdge(index[prev], index[sid], np.eye(4), info, uncertain=False))
        for c in loops:
            # T_st maps source onto target: Open3D's edge (source, target) with P_t T_st = P_s
            g.edges.append(REG.PoseGraphEdge(index[c.source], index[c.target], c.transformation, c.information,
                                             uncertain=True))
        option = REG.GlobalOptimizationOption(max_correspondence_distance=self.max_correspondence_distance,
                                              edge_prune_threshold=self.l_min,
                                              preference_loop_closure=self.loop_lambda, reference_node=0)
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            REG.global_optimization(g, REG.GlobalOptimizationLevenbergMarquardt(),
                                    REG.GlobalOptimizationConvergenceCriteria(), option)
        kept = {(e.source_node_id, e.target_node_id) for e in g.edges if e.uncertain}
        accepted = [c for c in loops if (index[c.source], index[c.target]) in kept]
        rejected = [c for c in loops if (index[c.source], index[c.target]) not in kept]
        corrections = {sid: np.asarray(g.nodes[index[sid]].pose).copy() for sid in ids}
        return PGOResult(corrections, accepted, rejected)
