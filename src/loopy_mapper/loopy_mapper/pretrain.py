"""loopy-pretrain-decoder: trains the geometry decoder h that SLAM keeps frozen.

The paper loads NICE-SLAM's pretrained decoder, which cannot be downloaded here. We train our own with the
same objective SLAM later uses (rendered depth L1, Eq. 4 without colour), jointly with fresh per-point
geometry features, on generated rooms whose seeds differ from the bundled bag's; then only the decoder is
kept. Deterministic from the seed.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from loopy_msgs_py.slam_config import SlamConfig
from loopy_msgs_py.synthetic.generate import SequenceSpec
from loopy_msgs_py.synthetic.renderer import RoomRenderer
from loopy_msgs_py.synthetic.room import build_room
from loopy_msgs_py.synthetic.trajectory import loop_trajectory

from .decoders import PRETRAINED_GEOMETRY, Decoders
from .frame import prepare_frame
from .mapping import Keyframe, RayPool, add_points
from .neural_point_cloud import NeuralPointCloud
from .rendering import decode_and_composite


def scene_pool(seed: int, views: int, cfg: SlamConfig, rng, width=160, height=120):
    spec = SequenceSpec(width=width, height=height, seed=seed)
    intr = spec.intrinsics()
    # Scene settings fixed here (not the generator's current defaults) so the shipped weights stay reproducible.
    renderer = RoomRenderer(build_room(seed, n_boxes=6, n_cylinders=3), intr)
    poses = loop_trajectory(120, seed=seed, outward_deg=35.0)[:: 120 // views][:views]
    cloud = NeuralPointCloud(cfg.points.feature_dim, 'cpu', cfg.points.feature_init_std, seed)
    kfs = []
    for i, T in enumerate(poses):
        rgb, depth, _ = renderer.render(T)
        f = prepare_frame(rgb, depth, intr, cfg.points)
        add_points(cloud, f, T, cfg, rng)
        kfs.append(Keyframe(f, T, i))
    return cloud, RayPool(cloud, kfs, 3000, cfg, rng)


def pretrain(out: Path, seeds=(101, 102, 103), views: int = 8, iters: int = 1500, seed: int = 0,
             log=print) -> Path:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    cfg = SlamConfig()
    dec = Decoders(cfg.points.feature_dim, seed)
    scenes = [scene_pool(s, views, cfg, rng) for s in seeds]
    feats = [torch.nn.Parameter(c.f_geo[p.global_index].clone()) for c, p in scenes]
    opt = torch.optim.Adam([{'params': list(dec.geometry.parameters()), 'lr': 1e-3},
                            {'params': feats, 'lr': cfg.mapping.lr_geo_feat}])
    t0 = time.monotonic()
    for it in range(iters):
        k = it % len(scenes)
        _, pool = scenes[k]
        ok = torch.nonzero(pool.ray_valid).squeeze(1)
        rays = ok[torch.as_tensor(rng.choice(len(ok), 4000, replace=False))]
        res = decode_and_composite(dec, pool.x[rays], pool.z[rays], pool.features(feats[k], pool.samples(rays)), None,
                                   pool.sample_valid[rays], cfg.render)
        loss = (res.depth - pool.depth_obs[rays]).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if it % 100 == 0 or it == iters - 1:
            log(f'iter {it:5d}  depth L1 {loss.item() * 100:.3f} cm  ({time.monotonic() - t0:.0f} s)')
    out.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v for k, v in dec.state_dict().items() if k.startswith('geometry.')}
    from safetensors.torch import save_file
    save_file({k: v.detach().contiguous() for k, v in state.items()}, str(out),
              metadata={'seeds': ' '.join(map(str, seeds)), 'iters': str(iters), 'seed': str(seed)})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='loopy-pretrain-decoder', description=__doc__)
    ap.add_argument('--out', default=str(PRETRAINED_GEOMETRY))
    ap.add_argument('--seeds', type=int, nargs='+', default=[101, 102, 103], help='generator rooms')
    ap.add_argument('--views', type=int, default=8)
    ap.add_argument('--iters', type=int, default=1500)
    ap.add_argument('--seed', type=int, default=0)
    a = ap.parse_args(argv)
    # One thread: multi-threaded float reductions differ run to run, and 1500 Adam steps amplify that.
    torch.set_num_threads(1)
    print(pretrain(Path(a.out), tuple(a.seeds), a.views, a.iters, a.seed))
    return 0


if __name__ == '__main__':
    sys.exit(main())
