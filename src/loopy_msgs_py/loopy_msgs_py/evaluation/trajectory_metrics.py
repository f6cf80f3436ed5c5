"""ATE RMSE after rigid Horn/Umeyama alignment (no scale) and RPE, for TUM-format trajectories.

The closed-form alignment is written out (a few lines of SVD); evo computes the same and serves as the
cross-check in the tests.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..rotation import rotation_angle_deg
from ..time_sync import match_sorted


def read_tum_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps (N,), poses (N, 4, 4)) from 'stamp tx ty tz qx qy qz qw' lines."""
    rows = [line.split() for line in Path(path).read_text().splitlines()
            if line.strip() and not line.lstrip().startswith('#')]
    data = np.array(rows, dtype=np.float64).reshape(-1, 8)
    poses = np.tile(np.eye(4), (len(data), 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(data[:, 4:8]).as_matrix() if len(data) else poses[:, :3, :3]
    poses[:, :3, 3] = data[:, 1:4]
    return data[:, 0], poses


def write_tum_trajectory(path: str | Path, stamps, poses) -> None:
    lines = []
    for s, T in zip(stamps, poses):
        q = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()
        lines.append(f'{s:.6f} ' + ' '.join(f'{v:.9f}' for v in (*np.asarray(T)[:3, 3], *q)))
    Path(path).write_text('# timestamp tx ty tz qx qy qz qw\n' + '\n'.join(lines) + ('\n' if lines else ''))


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, float]:
    """(4x4 rigid T, scale s) minimising sum |dst - (s R src + t)|^2 (Umeyama 1991); s = 1 without scale
    (Horn's solution). T holds s R in its rotation block when with_scale."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    cov = (dst - mu_d).T @ (src - mu_s) / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    var_s = ((src - mu_s) ** 2).sum(1).mean()
    scale = float(np.trace(np.diag(D) @ S) / var_s) if with_scale and var_s > 0 else 1.0
    T = np.eye(4)
    T[:3, :3] = scale * (U @ S @ Vt)
    T[:3, 3] = mu_d - T[:3, :3] @ mu_s
    return T, scale


def umeyama_rigid(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """4x4 rigid transform T minimising sum |dst - T src|^2."""
    return umeyama(src, dst)[0]


@dataclass
class TrajectoryReport:
    ate_rmse_m: float
    ate_mean_m: float
    ate_max_m: float
    rpe_trans_rmse_m: float
    rpe_rot_rmse_deg: float
    matched: int
    alignment: np.ndarray
    errors: np.ndarray            # per matched pose, after alignment
    est_aligned: np.ndarray       # (M, 3)
    gt_positions: np.ndarray      # (M, 3)
    sim3_scale: float = 1.0       # the scale a similarity alignment needs (1 = no scale bias)
    ate_rmse_sim3_m: float = float('nan')
    est_stamps: np.ndarray | None = None  # (M,) the stamps of the matched estimated poses, as ``errors``
    pairs: np.ndarray | None = None       # (M, 2) indices of each matched (estimated, ground-truth) pose

    def rmse_after(self, t_s: float) -> float:
        """RMSE of the errors (the whole trajectory aligned) of the poses stamped after ``t_s`` (NaN if none)."""
        late = self.errors[self.est_stamps > t_s]
        return float(np.sqrt(np.mean(late ** 2))) if len(late) else float('nan')

    def to_dict(self) -> dict:
        return {'ate_rmse_m': self.ate_rmse_m, 'sim3_scale': self.sim3_scale, 'ate_rmse_sim3_m': self.ate_rmse_sim3_m,
                'ate_mean_m': self.ate_mean_m, 'ate_max_m': self.ate_max_m,
                'rpe_trans_rmse_m': self.rpe_trans_rmse_m, 'rpe_rot_rmse_deg': self.rpe_rot_rmse_deg,
                'poses_matched': self.matched}


def evaluate_trajectory(est_stamps, est_poses, gt_stamps, gt_poses, max_dt: float = 0.02,
                        rpe_delta: int = 1) -> TrajectoryReport:
    pairs = match_sorted(est_stamps, gt_stamps, max_dt)
    if len(pairs) < 3:
        raise ValueError(f'only {len(pairs)} poses match in time (max_dt {max_dt} s); cannot align')
    ie, ig = np.array(pairs).T
    E, G = np.asarray(est_poses)[ie], np.asarray(gt_poses)[ig]
    T = umeyama_rigid(E[:, :3, 3], G[:, :3, 3])
    aligned = E[:, :3, 3] @ T[:3, :3].T + T[:3, 3]
    err = np.linalg.norm(aligned - G[:, :3, 3], axis=1)
    T_s, scale = umeyama(E[:, :3, 3], G[:, :3, 3], with_scale=True)
    err_s = np.linalg.norm(E[:, :3, 3] @ T_s[:3, :3].T + T_s[:3, 3] - G[:, :3, 3], axis=1)
    # RPE between poses rpe_delta apart (alignment-free).
    d = rpe_delta
    rel_t, rel_r = [], []
    for k in range(len(E) - d):
        de = np.linalg.inv(E[k]) @ E[k + d]
        dg = np.linalg.inv(G[k]) @ G[k + d]
        delta = np.linalg.inv(dg) @ de
        rel_t.append(np.linalg.norm(delta[:3, 3]))
        rel_r.append(rotation_angle_deg(delta))
    rms = lambda v: float(np.sqrt(np.mean(np.square(v)))) if len(v) else float('nan')  # noqa: E731
    return TrajectoryReport(rms(err), float(err.mean()), float(err.max()), rms(rel_t), rms(rel_r),
                            len(pairs), T, err, aligned, G[:, :3, 3], scale, rms(err_s),
                            np.asarray(est_stamps, float)[ie], np.stack([ie, ig], 1))
