"""Loop edge constraints: coarse FPFH + RANSAC on downsampled submap surfaces, then point-to-plane ICP at
full resolution (optionally after a coarse ICP stage), the edge's information matrix, and the prefilter of the
paper's supplementary."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from loopy_msgs_py.slam_config import RegistrationConfig

REG = o3d.pipelines.registration


@dataclass
class Constraint:
    source: int                         # submap ids
    target: int
    transformation: np.ndarray          # source frame -> target frame
    information: np.ndarray             # 6x6
    fitness: float                      # inlier correspondences / points in the target
    rmse: float                         # ICP's inlier RMSE (NaN for an odometry edge: nothing is registered)

    @property
    def translation(self) -> float:
        return float(np.linalg.norm(self.transformation[:3, 3]))


@dataclass
class Surface:
    """A submap surface ready for registration: the points ICP aligns, with normals, the coarse ICP stage's
    points, and the downsampled points with their FPFH features (computed once per submap, reused by every
    pair it is in)."""
    cloud: o3d.geometry.PointCloud
    down: o3d.geometry.PointCloud
    fpfh: object
    coarse: o3d.geometry.PointCloud | None = None   # None: ICP runs at full resolution only

    @staticmethod
    def of(cloud: o3d.geometry.PointCloud, voxel: float = RegistrationConfig.voxel,
           icp_voxel: float = RegistrationConfig.icp_voxel) -> 'Surface':
        """``icp_voxel`` > 0: ICP first aligns the surface averaged over voxels of that size (positions and
        normals), then finishes on every TSDF vertex (docs/deviations.md 36)."""
        if len(cloud.points) < RegistrationConfig.min_correspondences:
            return Surface(cloud, cloud, None)            # too small to register; register() says None
        if not cloud.has_normals():
            cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.05, max_nn=30))
        coarse = None
        if icp_voxel > 0:
            coarse = cloud.voxel_down_sample(icp_voxel)
            coarse.normalize_normals()
        down = cloud.voxel_down_sample(voxel)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        fpfh = REG.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
        return Surface(cloud, down, fpfh, coarse)


def registrable(surface: Surface | o3d.geometry.PointCloud, cfg: RegistrationConfig) -> Surface | None:
    """A Surface with its features, or None when it has too few points to register."""
    if not isinstance(surface, Surface):
        enough = len(surface.points) >= cfg.min_correspondences
        surface = Surface.of(surface, cfg.voxel, cfg.icp_voxel) if enough else None
    if surface is None or len(surface.cloud.points) < cfg.min_correspondences:
        return None
    return surface


def coarse_alignment(source: Surface, target: Surface, cfg: RegistrationConfig) -> np.ndarray:
    """FPFH + RANSAC on the downsampled surfaces: T mapping ``source`` onto ``target``."""
    o3d.utility.random.seed(cfg.seed)
    coarse = REG.registration_ransac_based_on_feature_matching(
        source.down, target.down, source.fpfh, target.fpfh, True, cfg.ransac_distance,
        REG.TransformationEstimationPointToPoint(False), 3,
        [REG.CorrespondenceCheckerBasedOnEdgeLength(cfg.edge_length),
         REG.CorrespondenceCheckerBasedOnDistance(cfg.ransac_distance)],
        REG.RANSACConvergenceCriteria(cfg.ransac_iterations, cfg.ransac_confidence))
    return np.asarray(coarse.transformation)


def pull_in(source: Surface, target: Surface, start: np.ndarray, cfg: RegistrationConfig,
            factor: float = 3.0) -> np.ndarray:
    """Point-to-plane ICP on the downsampled surfaces with ``factor`` times the ICP distance, from a start that
    may be farther off than refine_alignment's distance reaches (a place link: the tracker's registration of one
    frame, against the keyframe's tracked pose)."""
    coarse = REG.registration_icp(source.down, target.down, factor * cfg.icp_distance, start,
                                  REG.TransformationEstimationPointToPlane(),
                                  REG.ICPConvergenceCriteria(max_iteration=cfg.icp_iterations))
    T = np.asarray(coarse.transformation)
    return T if np.all(np.isfinite(T)) else start


def refine_alignment(source: Surface, target: Surface, source_id: int, target_id: int, start: np.ndarray,
                     cfg: RegistrationConfig) -> Constraint | None:
    """Point-to-plane ICP on the full-resolution surfaces from ``start`` (from the coarse stage's result where
    both surfaces have one), and the edge's information matrix; None when the result is degenerate (too little
    overlap)."""
    def icp(a, b, T, iterations):
        return REG.registration_icp(a, b, cfg.icp_distance, T, REG.TransformationEstimationPointToPlane(),
                                    REG.ICPConvergenceCriteria(max_iteration=iterations))
    iterations = cfg.icp_iterations
    if source.coarse is not None and target.coarse is not None:
        T = np.asarray(icp(source.coarse, target.coarse, start, iterations).transformation)
        start, iterations = (T, cfg.icp_fine_iterations) if np.all(np.isfinite(T)) else (start, iterations)
    source, target = source.cloud, target.cloud
    fine = icp(source, target, start, iterations)
    T = np.asarray(fine.transformation)
    n_corr = len(fine.correspondence_set)
    fitness = n_corr / max(len(target.points), 1)
    if not np.all(np.isfinite(T)) or n_corr < cfg.min_correspondences or fitness < cfg.min_fitness:
        return None
    info = REG.get_information_matrix_from_point_clouds(source, target, cfg.icp_distance, T)
    if not np.all(np.isfinite(info)) or np.linalg.matrix_rank(info) < 6:
        return None
    return Constraint(source_id, target_id, T, np.asarray(info), fitness, float(fine.inlier_rmse))


def identity_constraint(source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud, source_id: int,
                        target_id: int, cfg: RegistrationConfig) -> Constraint | None:
    """The paper's odometry edge between adjacent submaps: an identity constraint (a submap starts in its
    predecessor's frame), weighted by the information of the surfaces' correspondences at the identity; None
    when they barely overlap. No registration: its transformation would not be used."""
    if len(source.points) < cfg.min_correspondences or len(target.points) < cfg.min_correspondences:
        return None
    info = np.asarray(REG.get_information_matrix_from_point_clouds(source, target, cfg.icp_distance, np.eye(4)))
    if not np.all(np.isfinite(info)):
        return None
    n_corr = int(round(info[5, 5]))             # each correspondence adds 1 to every translation diagonal entry
    fitness = n_corr / max(len(target.points), 1)
    if n_corr < cfg.min_correspondences or fitness < cfg.min_fitness or np.linalg.matrix_rank(info) < 6:
        return None
    return Constraint(source_id, target_id, np.eye(4), info, fitness, float('nan'))


def register(source: Surface | o3d.geometry.PointCloud, target: Surface | o3d.geometry.PointCloud,
             source_id: int, target_id: int, cfg: RegistrationConfig = RegistrationConfig()) -> Constraint | None:
    """T mapping ``source`` onto ``target`` (both in their own submap frames), or None when degenerate."""
    source, target = registrable(source, cfg), registrable(target, cfg)
    if source is None or target is None:
        return None
    return refine_alignment(source, target, source_id, target_id, coarse_alignment(source, target, cfg), cfg)


def prefilter(loops: list[Constraint], sigma_min: float, f_min: float) -> list[Constraint]:
    """The supplementary's prefilter: keep loops with fitness >= f_min, then drop the largest translation
    magnitudes (by decreasing percentile) until the remaining magnitudes' std is below sigma_min."""
    kept = [c for c in loops if c.fitness >= f_min]
    if len(kept) < 2:
        return kept
    mags = np.array([c.translation for c in kept])
    for pct in range(100, 0, -5):
        t_min = np.percentile(mags, pct)
        inside = mags <= t_min
        if inside.sum() <= 1 or mags[inside].std() < sigma_min:
            return [c for c, ok in zip(kept, inside) if ok]
    return []
