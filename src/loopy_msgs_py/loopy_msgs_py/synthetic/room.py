"""A procedurally built room: walls, floor, ceiling, furniture-like boxes and cylinders, with textures."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from .texture import Decal, SurfaceTexture, ValueNoise


@dataclass
class SceneObject:
    name: str
    mesh: o3d.geometry.TriangleMesh
    texture: SurfaceTexture


@dataclass
class Room:
    size: np.ndarray                      # (x, y, z) extent in metres; floor at z = 0, centred in x, y
    objects: list[SceneObject]
    decals: list[Decal]
    noise: ValueNoise
    light: np.ndarray = field(default_factory=lambda: np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8]))

    def gt_mesh(self) -> o3d.geometry.TriangleMesh:
        """All objects in one mesh: the reference for reconstruction metrics."""
        out = o3d.geometry.TriangleMesh()
        for obj in self.objects:
            out += obj.mesh
        out.remove_duplicated_vertices()
        return out

    def shade(self, pts: np.ndarray, normals: np.ndarray, object_index: np.ndarray) -> np.ndarray:
        """RGB in [0, 1] for surface points: albedo x (ambient + Lambert), view-independent."""
        col = np.zeros((len(pts), 3))
        for k, obj in enumerate(self.objects):
            m = object_index == k
            if m.any():
                col[m] = obj.texture.albedo(pts[m], self.noise)
        for d in self.decals:
            d.paint(pts, col)
        lambert = np.abs(normals @ self.light)
        return np.clip(col * (0.55 + 0.45 * lambert)[:, None], 0.0, 1.0)


def _box(lo, hi) -> o3d.geometry.TriangleMesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = o3d.geometry.TriangleMesh.create_box(*(hi - lo))
    m.translate(lo)
    return m


def _random_color(rng) -> np.ndarray:
    hue = rng.random()
    import colorsys
    return np.array(colorsys.hsv_to_rgb(hue, 0.35 + 0.5 * rng.random(), 0.45 + 0.5 * rng.random()))


def build_room(seed: int = 0, size=(6.0, 5.0, 2.8), n_boxes: int = 14, n_cylinders: int = 5,
               n_decals: int = 140) -> Room:
    """Deterministic room from ``seed``. Furniture stands along the walls so a central loop stays free."""
    rng = np.random.default_rng(seed)
    sx, sy, sz = size
    t = 0.1
    objs: list[SceneObject] = []

    def tex(pattern='noise', scale=None, period=0.5):
        return SurfaceTexture(_random_color(rng), _random_color(rng),
                              scale if scale is not None else rng.uniform(1.0, 4.0), pattern, period)

    objs.append(SceneObject('floor', _box((-sx / 2, -sy / 2, -t), (sx / 2, sy / 2, 0)), tex('tiles', 2.0, 0.5)))
    objs.append(SceneObject('ceiling', _box((-sx / 2, -sy / 2, sz), (sx / 2, sy / 2, sz + t)), tex('noise', 1.5)))
    walls = [((-sx / 2 - t, -sy / 2, 0), (-sx / 2, sy / 2, sz)), ((sx / 2, -sy / 2, 0), (sx / 2 + t, sy / 2, sz)),
             ((-sx / 2, -sy / 2 - t, 0), (sx / 2, -sy / 2, sz)), ((-sx / 2, sy / 2, 0), (sx / 2, sy / 2 + t, sz))]
    for i, (lo, hi) in enumerate(walls):
        objs.append(SceneObject(f'wall{i}', _box(lo, hi), tex('stripes' if i % 2 else 'noise',
                                                              period=rng.uniform(0.3, 0.9))))
    # Furniture along the walls, inside a margin band.
    for i in range(n_boxes):
        w, d, h = rng.uniform(0.4, 1.2), rng.uniform(0.3, 0.7), rng.uniform(0.4, 1.6)
        side = i % 4
        if side < 2:
            x = (-1 if side == 0 else 1) * (sx / 2 - d / 2 - 0.05)
            y = rng.uniform(-sy / 2 + w, sy / 2 - w)
            lo, hi = (x - d / 2, y - w / 2, 0), (x + d / 2, y + w / 2, h)
        else:
            y = (-1 if side == 2 else 1) * (sy / 2 - d / 2 - 0.05)
            x = rng.uniform(-sx / 2 + w, sx / 2 - w)
            lo, hi = (x - w / 2, y - d / 2, 0), (x + w / 2, y + d / 2, h)
        objs.append(SceneObject(f'box{i}', _box(lo, hi), tex('noise' if i % 2 else 'stripes',
                                                             period=rng.uniform(0.1, 0.3))))
    for i in range(n_cylinders):
        r, h = rng.uniform(0.12, 0.3), rng.uniform(0.6, 2.0)
        ang = rng.uniform(0, 2 * np.pi)
        x, y = np.cos(ang) * (sx / 2 - 0.6), np.sin(ang) * (sy / 2 - 0.6)
        cyl = o3d.geometry.TriangleMesh.create_cylinder(r, h, resolution=48, split=4)
        cyl.translate((x, y, h / 2))
        objs.append(SceneObject(f'cylinder{i}', cyl, tex('stripes', period=rng.uniform(0.1, 0.4))))
    # Posters on the walls: flat boxes straddling the wall planes, some with checker patterns (corners for ORB).
    decals = []
    for i in range(n_decals):
        wall = rng.integers(4)
        w, h = rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.7)
        zc = rng.uniform(0.3 + h / 2, sz - 0.2 - h / 2)
        if wall < 2:
            x = (-1 if wall == 0 else 1) * sx / 2
            yc = rng.uniform(-sy / 2 + w, sy / 2 - w)
            lo, hi = (x - 0.02, yc - w / 2, zc - h / 2), (x + 0.02, yc + w / 2, zc + h / 2)
        else:
            y = (-1 if wall == 2 else 1) * sy / 2
            xc = rng.uniform(-sx / 2 + w, sx / 2 - w)
            lo, hi = (xc - w / 2, y - 0.02, zc - h / 2), (xc + w / 2, y + 0.02, zc + h / 2)
        decals.append(Decal(np.array(lo), np.array(hi), rng.random(3),
                            checker=rng.choice([0.0, 0.0, 0.05, 0.1])))
    for o in objs:
        o.mesh.compute_triangle_normals()
    return Room(np.array(size), objs, decals, ValueNoise(seed + 1))
