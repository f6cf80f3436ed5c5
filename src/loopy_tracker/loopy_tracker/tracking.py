"""Frame-to-model tracking (Eq. 3): the camera pose that re-renders the observed depth and colour.

The objective is the paper's: sum |D - D^| / sqrt(S^_D) + lambda_t |I - I^| over sampled pixels, pixels whose
depth residual is far above the median masked as outliers. Two solvers minimise it from an initial guess
(motion_prior):

- ``adam`` (the paper's): a quaternion and a translation optimised with Adam; the lowest-loss pose is kept.
- ``gauss_newton``: Levenberg-Marquardt over a 6-dof increment (rotation about the camera centre, then
  translation) with per-ray residuals D - D^ / sigma and lambda_t (I - I^), IRLS weights that turn the
  squared residuals into the paper's L1 (Huber), and Jacobians by the chain rule: autograd gives each ray's
  residual gradient with respect to its own sample positions (one batched backward pass), and those move
  with the pose as dx = dt + dw x (x - t). Neighbours are searched again at every iteration. Measured
  against Adam in docs/deviations.md (18).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from loopy_mapper.decoders import Decoders
from loopy_mapper.frame import PreparedFrame, sample_pixels
from loopy_mapper.neural_point_cloud import NeuralPointCloud
from loopy_mapper.rendering import render_rays
from loopy_msgs_py.slam_config import SlamConfig

SOLVERS = ('adam', 'gauss_newton')


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(x, y, z, w) -> 3x3, differentiable; q need not be normalised."""
    x, y, z, w = q / q.norm()
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)]),
        torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)]),
        torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)])])


@dataclass
class TrackingResult:
    T_wc: np.ndarray
    loss: float
    iterations: int             # iterations actually run
    valid_rays: int
    converged: bool = True      # False: the solver stopped without improving on the guess (pose = guess)
    covariance: np.ndarray | None = None   # 6x6 over (rotation, translation) world increments (Gauss-Newton)


@dataclass
class Linearisation:
    """Eq. 3 around one pose, for a Levenberg-Marquardt step."""
    resid: torch.Tensor         # (R, 4): depth / sigma, lambda_t * colour
    weights: torch.Tensor       # (R, 4) IRLS weights (0 on outliers)
    J: torch.Tensor | None      # (R, 4, 6) d resid / d (rotation, translation) increment
    loss: float                 # the L1 loss of Eq. 3 over the inliers
    per_ray: torch.Tensor       # (R,) per-ray L1 loss
    inliers: torch.Tensor       # (R,) bool
    sigma: torch.Tensor | float  # (R,) the depth stds the residuals are divided by


class FrameTracker:
    def __init__(self, cfg: SlamConfig):
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed + 1)
        if cfg.tracking.solver not in SOLVERS:
            raise ValueError(f'tracking solver must be one of {SOLVERS}, got {cfg.tracking.solver!r}')

    def track(self, cloud: NeuralPointCloud, decoders: Decoders, frame: PreparedFrame, init_T_wc: np.ndarray,
              iters: int | None = None) -> TrackingResult:
        tc = self.cfg.tracking
        iters = tc.iters if iters is None else iters
        pix = sample_pixels(frame, tc.pixels, self.rng, tc.pixel_sampling, tc.gradient_pool)
        solve = self._gauss_newton if tc.solver == 'gauss_newton' else self._adam
        return solve(cloud, decoders, frame, pix, init_T_wc, max(iters, 1))

    def _render(self, cloud, decoders, frame, pix, R, t, sample_grad=False):
        idx = torch.as_tensor(pix, device=frame.depth.device)
        rc, pc = self.cfg.render, self.cfg.points
        return render_rays(cloud, decoders, t.expand(len(pix), 3), frame.dirs_cam[idx] @ R.T, frame.depth[idx],
                           2 * frame.r_add[pix], rc, pc.knn, pc.min_neighbors, sample_grad=sample_grad,
                           surface=self.cfg.tracking.depth == 'surface')

    def _residuals(self, res, frame, pix, sigma=None):
        """Per-ray depth residual / sigma, colour residual (R, 3), the inlier mask (Eq. 3 and its mask) and
        sigma: the one given, else ``depth_sigma``, else the rendered depth std (held constant, deviation 8).
        The rendered depth is the composite's (Eq. 2) or, with ``depth`` 'surface', the occupancy's 0.5
        crossing (rays without one are left out)."""
        tc = self.cfg.tracking
        idx = torch.as_tensor(pix, device=frame.depth.device)
        d_obs, c_obs = frame.depth[idx], frame.rgb[idx]
        valid = res.valid
        if tc.depth == 'surface':
            valid = valid & torch.isfinite(res.surface)
            depth_err = torch.nan_to_num(res.surface) - d_obs
        else:
            depth_err = res.depth - d_obs
        if valid.sum() < 10:
            return None
        med = depth_err.detach().abs()[valid].median()
        valid = valid & (depth_err.detach().abs() < tc.outlier_factor * med.clamp(min=1e-3))
        if sigma is None:
            sigma = tc.depth_sigma or torch.sqrt(res.variance.detach() + tc.variance_floor)
        return depth_err / sigma, res.color - c_obs, valid, sigma

    def _adam(self, cloud, decoders, frame, pix, init_T_wc, iters) -> TrackingResult:
        tc = self.cfg.tracking
        dev = frame.depth.device
        q = torch.tensor(Rotation.from_matrix(init_T_wc[:3, :3]).as_quat(), dtype=torch.float32, device=dev,
                         requires_grad=True)
        t = torch.tensor(init_T_wc[:3, 3], dtype=torch.float32, device=dev, requires_grad=True)
        opt = torch.optim.Adam([{'params': [q], 'lr': tc.lr_rot}, {'params': [t], 'lr': tc.lr_trans}])
        best = (float('inf'), init_T_wc.copy(), 0, 0)
        it = 0
        for it in range(iters):
            R = quat_to_matrix(q)
            r = self._residuals(self._render(cloud, decoders, frame, pix, R, t), frame, pix)
            if r is None:
                break
            rd, rc, valid, _ = r
            loss = (rd.abs() + tc.lambda_t * rc.abs().sum(-1))[valid].mean()
            value = float(loss.detach())
            if value < best[0]:
                T = np.eye(4)
                T[:3, :3] = R.detach().cpu().numpy()
                T[:3, 3] = t.detach().cpu().numpy()
                best = (value, T, int(valid.sum()), it)
            if it == iters - 1:
                break
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        return TrackingResult(best[1], best[0], it + 1, best[2], converged=best[3] > 0)

    def _linearise(self, cloud, decoders, frame, pix, T: np.ndarray, jacobian: bool = True, sigma=None):
        """Eq. 3 linearised at pose T (``jacobian`` False: residuals and loss only, J None), or None when
        fewer than 10 rays render. ``sigma``: normalise depth by these stds (those of the pose a trial step
        starts from, so that the step is judged on the objective its Jacobian describes)."""
        tc = self.cfg.tracking
        dev = frame.depth.device
        R = torch.as_tensor(T[:3, :3], dtype=torch.float32, device=dev)
        t = torch.as_tensor(T[:3, 3], dtype=torch.float32, device=dev)
        with torch.set_grad_enabled(jacobian):
            res = self._render(cloud, decoders, frame, pix, R, t, sample_grad=jacobian)
            r = self._residuals(res, frame, pix, sigma)
        if r is None:
            return None
        rd, rcol, valid, sigma = r
        # colour scaled by lambda_t itself, not its square root: the IRLS weights below make sum w r^2 the
        # L1 sum of |r|, in which a scale enters linearly
        resid = torch.cat([rd[:, None], tc.lambda_t * rcol], 1)          # (R, 4)
        J = None
        if jacobian:
            # d resid_k / d x_s for every ray at once: ray k's residual depends on its own samples only.
            eye = torch.eye(4, device=dev)[:, None, :].expand(4, len(pix), 4)
            g = torch.autograd.grad(resid, res.samples, grad_outputs=eye, is_grads_batched=True)[0]  # (4,R,S,3)
            x = res.samples.detach() - t
            J_t = g.sum(2)                                                    # (4, R, 3)
            J_w = torch.linalg.cross(x.expand_as(g), g, dim=-1).sum(2)        # (4, R, 3)
            J = torch.cat([J_w, J_t], -1).permute(1, 0, 2)                    # (R, 4, 6)
        resid = resid.detach()
        a = resid.abs()
        per_ray = a.sum(1)
        loss = float(per_ray[valid].mean())
        # IRLS: w = 1 / max(|r|, delta) turns sum w r^2 into the L1 loss of Eq. 3 beyond delta (Huber), with
        # delta a multiple of each residual's median magnitude, so well-fitting rays count as squares.
        delta = a[valid].median(0).values.clamp(min=1e-6) * tc.huber_delta
        w = valid[:, None].float() / torch.maximum(a, delta)
        return Linearisation(resid, w, J, loss, per_ray, valid, sigma)

    @staticmethod
    def _lower(trial: Linearisation | None, ref: Linearisation) -> bool:
        """Whether trial's loss is lower on the rays that are inliers at both poses (a pose must not win by
        turning hard rays into outliers)."""
        if trial is None:
            return False
        both = ref.inliers & trial.inliers
        return bool(both.sum() >= 10) and bool(trial.per_ray[both].mean() <= ref.per_ray[both].mean())

    def _gauss_newton(self, cloud, decoders, frame, pix, init_T_wc, iters) -> TrackingResult:
        """LM; its steps fall short (the loss along one keeps falling to 2 to 4 times its length), so an
        accepted step may be doubled (``lm_step_doublings``) while the loss, rendered without Jacobians,
        keeps falling (deviation 18 measures both)."""
        tc = self.cfg.tracking
        T = init_T_wc.copy()
        lin = self._linearise(cloud, decoders, frame, pix, T)
        if lin is None:
            return TrackingResult(T, float('nan'), 0, 0, converged=False)
        mu, moved, it = tc.lm_damping, False, 0
        for it in range(1, iters + 1):
            Jw = (lin.J * lin.weights[..., None]).reshape(-1, 6).double()
            H = Jw.T @ lin.J.reshape(-1, 6).double()
            b = Jw.T @ lin.resid.reshape(-1).double()
            H_damped = H + mu * torch.diag(torch.diagonal(H).clamp(min=1e-9))
            try:
                delta = -torch.linalg.solve(H_damped, b).cpu().numpy()
            except RuntimeError:
                break
            best, ref, step = None, lin, np.zeros(6)
            for k in range(tc.lm_step_doublings + 1):
                T_try = apply_increment(T, delta * 2 ** k)
                trial = self._linearise(cloud, decoders, frame, pix, T_try, jacobian=False, sigma=lin.sigma)
                if not self._lower(trial, ref):
                    break
                best, ref, step = T_try, trial, delta * 2 ** k
            if best is not None:
                T, moved = best, True
                lin = self._linearise(cloud, decoders, frame, pix, T)
                mu = max(mu / 4, 1e-6)
            else:
                mu *= 8
            # converged when the step taken (or, after a rejection, the one proposed) is small
            moved_by = step if best is not None else delta
            if np.linalg.norm(moved_by[:3]) < tc.stop_rotation and np.linalg.norm(moved_by[3:]) < tc.stop_translation:
                break
        return TrackingResult(T, lin.loss, it, int(lin.inliers.sum()), converged=moved,
                              covariance=self._covariance(lin))

    @staticmethod
    def _covariance(lin: Linearisation) -> np.ndarray | None:
        """sigma^2 (J^T W J)^-1 at the final pose, sigma^2 the weighted residual variance: the pose's
        Gauss-Newton uncertainty (None when the system is singular)."""
        Jw = (lin.J * lin.weights[..., None]).reshape(-1, 6).double()
        H = Jw.T @ lin.J.reshape(-1, 6).double()
        dof = max(int((lin.weights > 0).sum()) - 6, 1)
        s2 = float((lin.weights * lin.resid ** 2).sum()) / dof
        try:
            cov = torch.linalg.inv(H).cpu().numpy() * s2
        except RuntimeError:
            return None
        return cov if np.all(np.isfinite(cov)) else None


def apply_increment(T: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """T moved by a (rotation vector about the camera centre, translation) increment."""
    T_new = np.eye(4)
    T_new[:3, :3] = Rotation.from_rotvec(delta[:3]).as_matrix() @ T[:3, :3]
    T_new[:3, 3] = T[:3, 3] + delta[3:]
    return T_new
