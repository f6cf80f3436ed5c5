"""Typed configuration with the paper's defaults (Replica column), and preset loading.

Presets are the YAML files in ``loopy_msgs_py/config/presets`` (``/**: ros__parameters:`` sections, so the
same file feeds ``--params-file``); their flat keys map onto these dataclass fields by name.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

from loopy_msgs_py.presets import coerce, preset_params


@dataclass
class PointCloudConfig:
    dynamic_resolution: bool = True
    r_add_min: float = 0.02          # m, at strong colour edges
    r_add_max: float = 0.08          # m, on flat colour
    r_add_fixed: float = 0.04        # m, when dynamic_resolution is off
    grad_low: float = 0.05           # Sobel magnitude (grey in [0,1]) below which r_add = r_add_max
    grad_high: float = 0.4           # above which r_add = r_add_min
    query_factor: float = 2.0        # r_query = query_factor * r_add
    points_per_ray: int = 3          # added evenly in [band_near, band_far] * d
    add_pixels_uniform: int = 3000   # pixels proposed per mapping frame
    add_pixels_gradient: int = 1000
    feature_dim: int = 32
    color_hidden: int = 128          # colour decoder width (the paper's decoder size, 0.5 MB with h)
    feature_init_std: float = 0.1
    knn: int = 8
    min_neighbors: int = 2


@dataclass
class RenderConfig:
    samples: int = 5
    band_near: float = 0.98
    band_far: float = 1.02
    min_valid_samples: int = 3
    occupancy_scale: float = 0.1     # alpha = sigmoid(occupancy_scale * raw)
    # Mapping (and decoder pretraining) centre each ray's band on the observed depth times (1 + u),
    # u ~ U(-train_jitter, train_jitter), so the occupancy field must be right around the surface and not
    # only at the band centre (see docs/deviations.md).
    train_jitter: float = 0.01


@dataclass
class TrackingConfig:
    iters: int = 40
    pixels: int = 1500
    pixel_sampling: str = 'uniform'  # 'uniform' or 'gradient'
    gradient_pool: int = 75000
    lambda_t: float = 0.5
    lr_rot: float = 0.002
    lr_trans: float = 0.002
    outlier_factor: float = 10.0     # pixels whose depth residual exceeds this times the median are masked
    init: str = 'constant_velocity'  # initial guess: constant_velocity (paper), odometry, previous
    odometry_method: str = 'legacy'  # init odometry: Open3D 'legacy' or 'tensor' hybrid RGB-D odometry, or
                                     # 'model': the legacy guess aligned to a TSDF of the tracked frames
    odometry_depth_max: float = 6.0  # m, depth beyond this is ignored by the odometry
    model_voxel: float = 0.01        # m, the 'model' method's TSDF voxel (Open3D dense SLAM's default)
    model_depth_max: float = 3.0     # m, depth the 'model' method integrates and aligns (Kinect-class noise beyond)
    model_max_blocks: int = 9000     # voxel blocks the 'model' method's TSDF holds at most, below its initial
                                     # capacity of 10,000, so it never grows (beyond, rebuilt from 50 frames)
    variance_floor: float = 1e-4     # m^2 added to the rendered variance (Eq. 3 divides by its root; held constant)
    mode: str = 'neural'             # 'neural': the prior refined by the solver; 'odometry': the prior alone
    solver: str = 'adam'             # 'adam' (paper) or 'gauss_newton' (Levenberg-Marquardt, see deviations)
    lm_damping: float = 1e-3         # initial Levenberg-Marquardt damping (times diag(H))
    lm_step_doublings: int = 0       # an accepted LM step is doubled up to this many times while the loss falls
    huber_delta: float = 3.0         # IRLS: residuals below this times their median count as squares (Huber)
    stop_rotation: float = 2e-4      # rad: stop when an update rotates less than this ...
    stop_translation: float = 2e-4   # m: ... and moves less than this


@dataclass
class MappingConfig:
    every: int = 5
    keyframe_every: int = 5
    window: int = 12
    iters: int = 300
    first_iters: int = 1500          # more iterations on the first frame (Point-SLAM)
    pixels: int = 5000
    lambda_m: float = 0.1
    geometry_fraction: float = 0.4   # share of iterations in the geometry-only stage
    lr_geo_feat: float = 0.03
    lr_col_feat: float = 0.005
    lr_color_decoder: float = 0.005
    lr_pe: float = 0.005
    pool_factor: int = 4             # neighbours are precomputed for pool_factor * pixels rays per frame
    # end of capture (the paper gives no numbers for the refinement: a window of all global keyframes and
    # more iterations than a mapping step, here the first frame's budget)
    refine_iters: int = 1500
    refine_rays_per_view: int = 8000  # rays of each keyframe in the refinement's pool (deviation 28)
    mesh_voxel: float = 0.01         # m, TSDF fusion of the final renders
    mesh_every: int = 5              # render the depth of every Nth frame of the trajectory for the mesh
    quality_every: int = 10          # frames per render-quality pair: one mapped view, one held-back frame


@dataclass
class SlamConfig:
    preset: str = 'replica'
    device: str = 'cpu'
    seed: int = 0
    points: PointCloudConfig = field(default_factory=PointCloudConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)

    # flat preset keys -> (section, field)
    ALIASES = {
        'map_every': ('mapping', 'every'), 'keyframe_every': ('mapping', 'keyframe_every'),
        'mapping_window': ('mapping', 'window'), 'mapping_iters': ('mapping', 'iters'),
        'mapping_first_iters': ('mapping', 'first_iters'), 'mapping_pixels': ('mapping', 'pixels'),
        'lambda_m': ('mapping', 'lambda_m'), 'refine_iters': ('mapping', 'refine_iters'),
        'mesh_voxel_m': ('mapping', 'mesh_voxel'), 'mesh_every': ('mapping', 'mesh_every'),
        'quality_every': ('mapping', 'quality_every'), 'tracking_iters': ('tracking', 'iters'),
        'tracking_pixels': ('tracking', 'pixels'), 'tracking_pixel_sampling': ('tracking', 'pixel_sampling'),
        'tracking_gradient_pool': ('tracking', 'gradient_pool'), 'lambda_t': ('tracking', 'lambda_t'),
        'dynamic_resolution': ('points', 'dynamic_resolution'), 'color_hidden': ('points', 'color_hidden'),
        'tracking_init': ('tracking', 'init'), 'tracking_solver': ('tracking', 'solver'),
        'tracking_mode': ('tracking', 'mode'), 'odometry_method': ('tracking', 'odometry_method'),
        'odometry_depth_max': ('tracking', 'odometry_depth_max'), 'tracking_lr': ('tracking', 'lr_rot'),
        'tracking_lr_trans': ('tracking', 'lr_trans'),
    }

    def apply(self, params: dict) -> 'SlamConfig':
        """Set fields from flat keys (preset names, or 'section.field'); unknown keys are ignored here
        because the same preset file also configures the other nodes (the nodes reject what nobody reads)."""
        for key, value in params.items():
            if key in ('preset', 'device', 'seed'):
                setattr(self, key, coerce(key, value, getattr(self, key)))
                continue
            target = self.ALIASES.get(key) or (tuple(key.split('.', 1)) if '.' in key else None)
            if target is None:
                continue
            section = getattr(self, target[0], None)
            if section is None or target[1] not in {f.name for f in fields(section)}:
                raise ValueError(f'unknown parameter {key}')
            setattr(section, target[1], coerce(key, value, getattr(section, target[1])))
        return self

    @classmethod
    def keys(cls) -> set[str]:
        """Every key ``apply`` reads."""
        cfg = cls()
        return {'preset', 'device', 'seed', *cls.ALIASES} | {
            f'{f.name}.{g.name}' for f in fields(cfg) if f.name not in ('preset', 'device', 'seed')
            for g in fields(getattr(cfg, f.name))}


def load_preset(name: str, overrides: dict | None = None) -> SlamConfig:
    return SlamConfig().apply(preset_params(name)).apply(overrides or {})
