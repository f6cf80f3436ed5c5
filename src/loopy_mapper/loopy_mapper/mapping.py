"""Mapping (Eq. 4): grow the neural point cloud and optimise its features over a keyframe window.

Sample positions do not move during a mapping call, so neighbours and interpolation weights are computed
once for a pool of rays per window frame and reused by every iteration.
"""
from __future__ import annotations

import importlib
import threading
from dataclasses import dataclass

import numpy as np
import torch

from loopy_msgs_py.slam_config import SlamConfig

from .decoders import Decoders, mapping_dtype
from .frame import PreparedFrame, sample_pixels
from .neural_point_cloud import NeuralPointCloud, inverse_square_weights, weighted_rows
from .rendering import decode_and_composite, sample_depths


@dataclass
class Keyframe:
    frame: PreparedFrame
    T_wc: np.ndarray
    index: int


def world_rays(frame: PreparedFrame, T_wc: np.ndarray, pix: np.ndarray):
    R = torch.as_tensor(T_wc[:3, :3], dtype=torch.float32, device=frame.depth.device)
    t = torch.as_tensor(T_wc[:3, 3], dtype=torch.float32, device=frame.depth.device)
    idx = torch.as_tensor(pix, device=frame.depth.device)
    dirs = frame.dirs_cam[idx] @ R.T
    return t.expand(len(pix), 3), dirs


def add_points(cloud: NeuralPointCloud, frame: PreparedFrame, T_wc: np.ndarray, cfg: SlamConfig,
               rng: np.random.Generator) -> int:
    """Point-SLAM point adding: a location gets 3 points along its ray when no point lies within r_add."""
    pc = cfg.points
    pix = np.unique(np.concatenate([
        sample_pixels(frame, pc.add_pixels_uniform, rng, 'uniform'),
        sample_pixels(frame, pc.add_pixels_gradient, rng, 'gradient', pool=pc.add_pixels_gradient * 4)]))
    if len(pix) == 0:
        return 0
    d = frame.depth.cpu().numpy()[pix]
    dirs = frame.dirs_cam.cpu().numpy()[pix] @ T_wc[:3, :3].T
    p = T_wc[:3, 3] + dirs * d[:, None]
    r_add = frame.r_add[pix]
    keep = ~cloud.has_point_within(p, r_add)
    # thin the batch itself: one candidate per r_add-sized cell
    keys = np.floor(p[keep] / r_add[keep, None]).astype(np.int64)
    keys = np.concatenate([keys, np.round(r_add[keep] * 1000).astype(np.int64)[:, None]], 1)
    _, first = np.unique(keys, axis=0, return_index=True)
    sel = np.flatnonzero(keep)[np.sort(first)]
    if len(sel) == 0:
        return 0
    t = np.linspace(cfg.render.band_near, cfg.render.band_far, pc.points_per_ray)
    new = (T_wc[:3, 3] + dirs[sel, None, :] * (d[sel, None, None] * t[None, :, None])).reshape(-1, 3)
    cloud.add(new, np.repeat(pc.query_factor * r_add[sel], pc.points_per_ray))
    return len(new)


def frustum_overlap(kf: Keyframe, pts_world: np.ndarray) -> float:
    intr = kf.frame.intrinsics
    T_cw = np.linalg.inv(kf.T_wc)
    pc = pts_world @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = pc[:, 2]
    ok = z > 0.05
    u = intr.fx * pc[ok, 0] / z[ok] + intr.cx
    v = intr.fy * pc[ok, 1] / z[ok] + intr.cy
    inside = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    return float(inside.sum()) / max(len(pts_world), 1)


def select_window(keyframes: list[Keyframe], current: Keyframe, window: int, rng: np.random.Generator) -> list[Keyframe]:
    """The keyframes that overlap the current frustum most, plus the last keyframe and the current frame."""
    if not keyframes:
        return [current]
    pix = sample_pixels(current.frame, 200, rng)
    d = current.frame.depth.cpu().numpy()[pix]
    pts = current.T_wc[:3, 3] + (current.frame.dirs_cam.cpu().numpy()[pix] @ current.T_wc[:3, :3].T) * d[:, None]
    others = keyframes[:-1]
    scores = np.array([frustum_overlap(k, pts) for k in others])
    chosen = [others[i] for i in np.argsort(-scores)[:max(window - 2, 0)] if scores[i] > 0]
    return chosen + [keyframes[-1], current]


POOL_CHUNK = 100_000    # samples per neighbour search while a ray pool is built


class RayPool:
    """Rays of the window frames with fixed samples, neighbour weights and local feature indices."""

    def __init__(self, cloud: NeuralPointCloud, frames: list[Keyframe], n_per_frame: int, cfg: SlamConfig,
                 rng: np.random.Generator):
        rc, pc = cfg.render, cfg.points
        origins, dirs, depth, rgb, rq = [], [], [], [], []
        for kf in frames:
            pix = sample_pixels(kf.frame, n_per_frame, rng)
            o, d = world_rays(kf.frame, kf.T_wc, pix)
            origins.append(o)
            dirs.append(d)
            depth.append(kf.frame.depth[torch.as_tensor(pix)])
            rgb.append(kf.frame.rgb[torch.as_tensor(pix)])
            rq.append(2 * kf.frame.r_add[pix])
        o, d = torch.cat(origins), torch.cat(dirs)
        self.depth_obs, self.rgb_obs = torch.cat(depth), torch.cat(rgb)
        jitter = torch.as_tensor(rng.uniform(-rc.train_jitter, rc.train_jitter, len(self.depth_obs)),
                                 dtype=self.depth_obs.dtype, device=self.depth_obs.device)
        self.z = sample_depths(self.depth_obs * (1 + jitter), rc)
        self.x = o[:, None, :] + self.z[..., None] * d[:, None, :]
        r, s = self.z.shape
        # in chunks, the neighbour indices kept as int32 until they are made local, and the points used marked
        # instead of sorted out of the whole table: the search's float64 tables, the weights' (Q, K, 3)
        # temporaries and a whole pool's index copies were the mapper's peak memory (the end of capture's
        # refinement pool: 949 -> 1327 MB on 150 frames of the bundled bag; 1300 in chunks)
        xs, radius = self.x.reshape(-1, 3).cpu(), np.repeat(np.concatenate(rq), s)
        pos = torch.from_numpy(cloud.positions)
        idx, weights, valid = [], [], []
        used = torch.zeros(len(cloud), dtype=torch.bool)
        for c in range(0, len(xs), POOL_CHUNK):
            x = xs[c:c + POOL_CHUNK]
            nb = cloud.neighbours(x.numpy(), radius[c:c + POOL_CHUNK], pc.knn)
            valid.append(nb.valid(pc.min_neighbors))
            idx.append(nb.index.to(torch.int32))                  # not a view that keeps the K+1 table alive
            used[nb.index[nb.index >= 0]] = True
            weights.append(inverse_square_weights(pos[nb.index.clamp(min=0)], x, nb.index >= 0, nb.taper_sq(pos, x)))
            del nb
        self.sample_valid = torch.cat(valid).reshape(r, s).float()
        used = torch.nonzero(used).squeeze(1)
        self.global_index = used                                  # the points whose features matter
        lookup = torch.full((len(cloud),), -1, dtype=torch.long)
        lookup[used] = torch.arange(len(used))
        self.local = torch.empty((len(xs), pc.knn), dtype=torch.long)
        for c, i in zip(range(0, len(xs), POOL_CHUNK), idx):
            self.local[c:c + len(i)] = torch.where(i >= 0, lookup[i.clamp(min=0).long()], 0)
        del idx
        self.local = self.local.to(self.x.device)
        self.weights = torch.cat(weights).to(self.x.device)
        self.ray_valid = self.sample_valid.sum(1) >= rc.min_valid_samples

    def __len__(self) -> int:
        return len(self.depth_obs)

    def samples(self, rays: torch.Tensor) -> torch.Tensor:
        """Flat pool indices of the samples of ``rays``, in (ray, sample) order."""
        s = self.z.shape[1]
        return (rays[:, None] * s + torch.arange(s, device=rays.device)[None]).reshape(-1)

    def features(self, feats: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """Interpolated ``feats`` at the flat pool samples q, (len(q), C)."""
        return weighted_rows(feats, self.local[q], self.weights[q])


def preload_optimizer_runtime() -> threading.Thread:
    """A process's first torch.optim optimizer imports torch._dynamo (5 to 12 s on 2 cores). A session starts
    that import in the background when it is made: a tracker's first Adam solve comes after the first model,
    long after it is done; the mapper's first step still overlaps it (41.3 -> 39.7 s measured, in the noise)."""
    thread = threading.Thread(target=importlib.import_module, args=('torch._dynamo',), name='preload-torch-optim')
    thread.start()
    return thread


class Mapper:
    """Owns one neural point cloud and the decoders; maps frames with known poses."""

    def __init__(self, cfg: SlamConfig, decoders: Decoders, cloud: NeuralPointCloud | None = None):
        self.cfg, self.decoders = cfg, decoders
        self.cloud = cloud or NeuralPointCloud(cfg.points.feature_dim, cfg.device, cfg.points.feature_init_std,
                                               cfg.seed)
        self.keyframes: list[Keyframe] = []
        self.rng = np.random.default_rng(cfg.seed)
        self.dtype = mapping_dtype(cfg.mapping.precision, cfg.device)     # the decoders' matmuls in optimize

    def map(self, frame: PreparedFrame, T_wc: np.ndarray, index: int, iters: int | None = None,
            add: bool = True, is_keyframe: bool = False) -> dict:
        cfg = self.cfg
        current = Keyframe(frame, T_wc, index)
        added = add_points(self.cloud, frame, T_wc, cfg, self.rng) if add else 0
        window = select_window(self.keyframes, current, cfg.mapping.window, self.rng)
        loss = self.optimize(window, iters if iters is not None else cfg.mapping.iters)
        if is_keyframe:
            self.keyframes.append(current)
        return {'points_added': added, 'points': len(self.cloud), 'window': len(window), 'loss': loss,
                'keyframe': is_keyframe}

    def optimize(self, window: list[Keyframe], iters: int, fixed_decoders: bool = False,
                 rays_per_frame: int | None = None) -> float:
        """Eq. 4 over ``window``; ``fixed_decoders`` optimises only the point features (the final refinement,
        with the colour decoder and the encodings held). The ray pool holds ``rays_per_frame`` rays of each
        window frame (default: pool_factor times the pixels of an iteration, shared by the window)."""
        cfg, mc = self.cfg, self.cfg.mapping
        if iters <= 0 or len(self.cloud) == 0:
            return float('nan')
        per_frame = rays_per_frame or max(1, mc.pool_factor * mc.pixels // len(window))
        pool = RayPool(self.cloud, window, per_frame, cfg, self.rng)
        rays_ok = torch.nonzero(pool.ray_valid).squeeze(1)
        if len(rays_ok) == 0:
            return float('nan')
        gi = pool.global_index
        f_geo = torch.nn.Parameter(self.cloud.f_geo[gi].clone())
        f_col = torch.nn.Parameter(self.cloud.f_col[gi].clone())
        dec = self.decoders
        decoder_groups = [] if fixed_decoders else [
            {'params': dec.mlp_parameters('color'), 'lr': mc.lr_color_decoder},
            {'params': [dec.geometry.pe.B, dec.color.pe.B], 'lr': mc.lr_pe}]
        # fused: one kernel for all parameters, the same update (docs/deviations.md 48)
        geo_opt = torch.optim.Adam([{'params': [f_geo], 'lr': mc.lr_geo_feat}] +
                                   ([] if fixed_decoders else [{'params': [dec.geometry.pe.B], 'lr': mc.lr_pe}]),
                                   fused=True)
        col_opt = torch.optim.Adam([{'params': [f_geo], 'lr': mc.lr_geo_feat},
                                    {'params': [f_col], 'lr': mc.lr_col_feat}] + decoder_groups, fused=True)
        n_geo = int(round(iters * mc.geometry_fraction))
        loss_val = float('nan')
        with dec.computing_in(self.dtype):
            for it in range(iters):
                geometry_stage = it < n_geo
                rays = rays_ok[torch.as_tensor(self.rng.choice(len(rays_ok), min(mc.pixels, len(rays_ok)),
                                                               replace=False))]
                q = pool.samples(rays)
                fc = None if geometry_stage else (lambda keep: pool.features(f_col, q[keep]))
                res = decode_and_composite(dec, pool.x[rays], pool.z[rays], pool.features(f_geo, q), fc,
                                           pool.sample_valid[rays], cfg.render, surface=mc.surface_weight > 0)
                loss = (res.depth - pool.depth_obs[rays]).abs().mean()
                if mc.surface_weight > 0:
                    ok = torch.isfinite(res.surface)
                    if ok.any():
                        loss = loss + mc.surface_weight * (res.surface[ok] - pool.depth_obs[rays][ok]).abs().mean()
                if not geometry_stage:
                    loss = loss + mc.lambda_m * (res.color - pool.rgb_obs[rays]).abs().sum(-1).mean()
                opt = geo_opt if geometry_stage else col_opt
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                loss_val = float(loss.detach())
        with torch.no_grad():
            self.cloud.f_geo[gi] = f_geo.detach()
            self.cloud.f_col[gi] = f_col.detach()
        return loss_val
