"""Write a synthetic sequence in TUM-RGBD layout, plus gt_mesh.ply, intrinsics.yaml and scene.yaml."""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import yaml

from ..camera_model import Intrinsics
from ..evaluation.trajectory_metrics import write_tum_trajectory
from ..output_files import write_image, write_triangle_mesh
from .noise import kinect_depth_noise
from .renderer import RoomRenderer
from .room import build_room
from .trajectory import loop_trajectory

START_STAMP = 1_700_000_000.0


@dataclass
class SequenceSpec:
    frames: int = 300
    width: int = 320
    height: int = 240
    fov_x_deg: float = 63.0
    fps: float = 30.0
    seed: int = 0
    noise: bool = True
    loop_frames: int = 0    # frames of the whole loop (0: ``frames``); more gives the first part of a slower loop

    def intrinsics(self) -> Intrinsics:
        f = self.width / 2 / np.tan(np.deg2rad(self.fov_x_deg) / 2)
        return Intrinsics(self.width, self.height, float(f), float(f), self.width / 2 - 0.5, self.height / 2 - 0.5)


def generate_sequence(out: str | Path, spec: SequenceSpec = SequenceSpec(), progress=None) -> Path:
    out = Path(out)
    (out / 'rgb').mkdir(parents=True, exist_ok=True)
    (out / 'depth').mkdir(parents=True, exist_ok=True)
    intr = spec.intrinsics()
    room = build_room(spec.seed)
    renderer = RoomRenderer(room, intr)
    poses = loop_trajectory(max(spec.loop_frames, spec.frames), seed=spec.seed)[:spec.frames]
    rng = np.random.default_rng(spec.seed + 12345)
    rgb_lines, depth_lines, stamps = [], [], []
    for i, T in enumerate(poses):
        stamp = START_STAMP + i / spec.fps
        rgb, depth, cos_inc = renderer.render(T)
        if spec.noise:
            depth = kinect_depth_noise(depth, cos_inc, rng)
        name = f'{stamp:.6f}.png'
        write_image(out / 'rgb' / name, rgb[..., ::-1])
        write_image(out / 'depth' / name, np.clip(np.rint(depth * 5000.0), 0, 65535).astype(np.uint16))
        rgb_lines.append(f'{stamp:.6f} rgb/{name}')
        depth_lines.append(f'{stamp:.6f} depth/{name}')
        stamps.append(stamp)
        if progress:
            progress(i + 1, spec.frames)
    header = '# synthetic Loopy room, seed {}\n# timestamp {}\n'
    (out / 'rgb.txt').write_text(header.format(spec.seed, 'filename') + '\n'.join(rgb_lines) + '\n')
    (out / 'depth.txt').write_text(header.format(spec.seed, 'filename') + '\n'.join(depth_lines) + '\n')
    write_tum_trajectory(out / 'groundtruth.txt', stamps, poses)
    (out / 'intrinsics.yaml').write_text(yaml.safe_dump(intr.to_dict(), sort_keys=False))
    (out / 'scene.yaml').write_text(yaml.safe_dump({'generator': 'loopy_msgs_py.synthetic', **asdict(spec)},
                                                   sort_keys=False))
    write_triangle_mesh(out / 'gt_mesh.ply', room.gt_mesh())
    return out
