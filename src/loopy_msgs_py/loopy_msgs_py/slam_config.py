"""The one typed configuration of all three sessions, with the paper's defaults (Replica column).

Every tunable is a dataclass field declared with ``tunable``: its default, what it means, its flat preset /
ROS name where it has one, and its range. From that one table come the preset keys, ``SlamConfig.apply``
(for presets, ``-p key:=value`` and ``loopy-offline --set key=value``: the same names, an unknown one is an
error) and the nodes' ROS parameter declarations with their descriptions and ranges (node_runtime).
Presets are the YAML files in ``loopy_msgs_py/config/presets`` (``/**: ros__parameters:``), so the same
file feeds ``--params-file``. Any field also answers to its dotted path (``tracking.huber_delta``).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields, is_dataclass

from .presets import coerce, preset_params


def tunable(default, doc: str, key: str | None = None, lo=None, hi=None):
    """A configuration field: ``doc`` describes it, ``key`` is its flat preset / ROS name, [lo, hi] its
    range (a value outside it is refused)."""
    return field(default=default, metadata={'doc': doc, 'key': key, 'range': None if lo is None else (lo, hi)})


def section(kind):
    return field(default_factory=kind)


@dataclass
class PointCloudConfig:
    dynamic_resolution: bool = tunable(True, 'point density from colour gradients (else r_add_fixed)',
                                       'dynamic_resolution')
    r_add_min: float = tunable(0.02, 'm: point spacing at strong colour edges', lo=0.001, hi=1.0)
    r_add_max: float = tunable(0.08, 'm: point spacing on flat colour', lo=0.001, hi=1.0)
    r_add_fixed: float = tunable(0.04, 'm: point spacing when dynamic_resolution is off', lo=0.001, hi=1.0)
    grad_low: float = tunable(0.05, 'Sobel magnitude (grey in [0,1]) below which r_add = r_add_max', lo=0.0, hi=10.0)
    grad_high: float = tunable(0.4, 'Sobel magnitude above which r_add = r_add_min', lo=0.0, hi=10.0)
    query_factor: float = tunable(2.0, 'r_query = query_factor * r_add', lo=0.1, hi=10.0)
    points_per_ray: int = tunable(3, 'points added evenly in the depth band of each candidate pixel', lo=1, hi=100)
    add_pixels_uniform: int = tunable(3000, 'uniform candidate pixels per mapped frame', lo=0, hi=10_000_000)
    add_pixels_gradient: int = tunable(1000, 'highest-gradient candidate pixels per mapped frame', lo=0, hi=10_000_000)
    feature_dim: int = tunable(32, 'neural point feature size (the pretrained decoder takes 32)', lo=1, hi=1024)
    color_hidden: int = tunable(128, 'colour decoder width', 'color_hidden', lo=1, hi=4096)
    feature_init_std: float = tunable(0.1, 'std of new points\' feature initialisation', lo=0.0, hi=10.0)
    knn: int = tunable(8, 'neighbours interpolated per sample', lo=1, hi=64)
    min_neighbors: int = tunable(2, 'a sample with fewer neighbours in r_query is empty', lo=1, hi=64)


@dataclass
class RenderConfig:
    samples: int = tunable(5, 'samples per ray in the depth-guided band', lo=1, hi=1000)
    band_near: float = tunable(0.98, 'band start as a fraction of the guiding depth', lo=0.0, hi=1.0)
    band_far: float = tunable(1.02, 'band end as a fraction of the guiding depth', lo=1.0, hi=10.0)
    min_valid_samples: int = tunable(3, 'a ray with fewer non-empty samples is not rendered', lo=1, hi=1000)
    color_samples: int = tunable(0, "colour decoded at each ray's this many highest-weight samples, their weights "
                                 'renormalised (0: every sample, as the paper)', 'color_samples', lo=0, hi=1000)
    occupancy_scale: float = tunable(0.1, 'alpha = sigmoid(occupancy_scale * raw occupancy)', lo=1e-6, hi=1e3)
    # mapping (and decoder pretraining) centre each ray's band on the observed depth times (1 + u),
    # u ~ U(-train_jitter, train_jitter), so occupancy is right around the surface (docs/deviations.md)
    train_jitter: float = tunable(0.01, 'relative band-centre jitter of mapping rays', lo=0.0, hi=0.5)


@dataclass
class TrackingConfig:
    mode: str = tunable('neural', "'neural': the prior refined by the solver; 'odometry': the prior alone",
                        'tracking_mode')
    solver: str = tunable('adam', "'adam' (paper) or 'gauss_newton' (Levenberg-Marquardt)", 'tracking_solver')
    iters: int = tunable(40, 'solver iterations per frame', 'tracking_iters', lo=0, hi=100_000)
    pixels: int = tunable(1500, 'pixels per tracking iteration', 'tracking_pixels', lo=1, hi=10_000_000)
    pixel_sampling: str = tunable('uniform', "'uniform' or 'gradient' (from the gradient pool)",
                                  'tracking_pixel_sampling')
    gradient_pool: int = tunable(75000, 'highest-gradient pixels that gradient sampling draws from',
                                 'tracking_gradient_pool', lo=1, hi=10_000_000)
    lambda_t: float = tunable(0.5, 'colour weight of the tracking loss (Eq. 3)', 'lambda_t', lo=0.0, hi=1e3)
    lr_rot: float = tunable(0.002, 'Adam learning rate of the rotation', 'tracking_lr', lo=0.0, hi=1.0)
    lr_trans: float = tunable(0.002, 'Adam learning rate of the translation', 'tracking_lr_trans', lo=0.0, hi=1.0)
    outlier_factor: float = tunable(10.0, 'pixels whose depth residual exceeds this times the median are masked',
                                    lo=0.0, hi=1e6)
    init: str = tunable('constant_velocity', 'initial guess: constant_velocity (paper), odometry, previous',
                        'tracking_init')
    odometry_method: str = tunable('legacy', "motion prior: Open3D 'legacy' or 'tensor' hybrid RGB-D odometry, "
                                   "or 'model' (one of them aligned to a TSDF of the tracked frames)",
                                   'odometry_method')
    model_guess: str = tunable('legacy', "the frame-to-frame odometry the 'model' prior aligns from: 'legacy' "
                               "(20, 10, 5 iterations) or 'tensor' (10, 5, 3, and 30, 10, 3 after dropped frames; "
                               "half the prior's time)", 'model_guess')
    model_guess_after_drops: str = tunable('tensor', "the one it aligns from after frames a live tracker dropped "
                                           "(wide steps, which the tensor odometry's 30 coarse iterations reach "
                                           "more often)", 'model_guess_after_drops')
    odometry_depth_max: float = tunable(6.0, 'm: depth beyond this is ignored by the odometry',
                                        'odometry_depth_max', lo=0.1, hi=100.0)
    model_voxel: float = tunable(0.01, "m: the 'model' prior's TSDF voxel", lo=0.001, hi=1.0)
    model_depth_max: float = tunable(3.0, "m: depth the 'model' prior integrates and aligns", lo=0.1, hi=100.0)
    model_max_blocks: int = tunable(9000, "voxel blocks the 'model' prior's TSDF holds at most (beyond, it is "
                                    'rebuilt from its newest 50 frames)', lo=100, hi=10_000_000)
    depth: str = tunable('composite', "rendered depth the tracking loss compares: 'composite' (Eq. 2) or "
                         "'surface' (the occupancy's 0.5 crossing)", 'tracking_depth')
    depth_sigma: float = tunable(0.0, 'm: one depth std for every ray in place of the rendered one (0: the '
                                 'rendered std, Eq. 3)', 'tracking_depth_sigma', lo=0.0, hi=100.0)
    variance_floor: float = tunable(1e-4, 'm^2 added to the rendered depth variance (Eq. 3 divides by its root)',
                                    lo=0.0, hi=1.0)
    lm_damping: float = tunable(1e-3, 'initial Levenberg-Marquardt damping (times diag(H))', lo=0.0, hi=1e6)
    lm_step_doublings: int = tunable(3, 'an accepted LM step is doubled up to this many times while the loss '
                                     'falls', lo=0, hi=20)
    huber_delta: float = tunable(3.0, 'IRLS: residuals below this times their median count as squares',
                                 lo=0.0, hi=1e6)
    stop_rotation: float = tunable(2e-4, 'rad: stop when an update rotates less than this ...', lo=0.0, hi=1.0)
    stop_translation: float = tunable(2e-4, 'm: ... and moves less than this', lo=0.0, hi=1.0)
    relocalization: bool = tunable(True, 'after tracking loss, register each frame against the keyframes (ORB + '
                                   'PnP) and resume in the same map', 'relocalization')
    velocity_after_drops: bool = tunable(True, 'after frames a live tracker dropped, the frame-to-frame odometry '
                                         'starts from the last motion scaled to the time gap (else from no motion)',
                                         'odometry_velocity_after_drops')
    reloc_keyframe_every: int = tunable(5, 'every Nth tracked frame joins the relocalization keyframes', lo=1,
                                        hi=100_000)
    reloc_min_inliers: int = tunable(30, 'PnP inliers a relocalization needs', 'relocalization_min_inliers',
                                     lo=6, hi=100_000)
    new_chain_after: int = tunable(15, 'lost frames with depth after which a new submap chain starts (a later '
                                   'loop closure joins it)', 'relocalization_frames', lo=1, hi=100_000)
    min_depth_fraction: float = tunable(0.1, 'a frame with less of its pixels in depth range is lost',
                                        lo=0.0, hi=1.0)
    lockstep_model_lag: int = tunable(0, 'frames: lockstep tracks frame j against the model of the last frame '
                                      'mapped before j - lag', 'lockstep_model_lag', lo=0, hi=1000)


@dataclass
class MappingConfig:
    every: int = tunable(5, 'map every Nth frame (and every global keyframe)', 'map_every', lo=1, hi=100_000)
    keyframe_every: int = tunable(5, 'a mapped frame N frames after its submap start is a local keyframe',
                                  'keyframe_every', lo=1, hi=100_000)
    window: int = tunable(12, 'keyframes optimised with each mapped frame', 'mapping_window', lo=1, hi=10_000)
    iters: int = tunable(300, 'iterations per mapping step', 'mapping_iters', lo=0, hi=1_000_000)
    first_iters: int = tunable(1500, 'iterations on the first frame (Point-SLAM)', 'mapping_first_iters',
                               lo=0, hi=1_000_000)
    pixels: int = tunable(5000, 'pixels per mapping iteration', 'mapping_pixels', lo=1, hi=10_000_000)
    lambda_m: float = tunable(0.1, 'colour weight of the mapping loss', 'lambda_m', lo=0.0, hi=1e3)
    surface_weight: float = tunable(0.0, "weight of a depth loss on the occupancy's 0.5 crossing beside Eq. 4's "
                                    'composite depth', 'mapping_surface_weight', lo=0.0, hi=100.0)
    geometry_fraction: float = tunable(0.4, 'share of iterations in the geometry-only stage', lo=0.0, hi=1.0)
    lr_geo_feat: float = tunable(0.03, 'learning rate of the geometry features', lo=0.0, hi=10.0)
    lr_col_feat: float = tunable(0.005, 'learning rate of the colour features', lo=0.0, hi=10.0)
    lr_color_decoder: float = tunable(0.005, 'learning rate of the colour decoder', lo=0.0, hi=10.0)
    lr_pe: float = tunable(0.005, 'learning rate of the colour decoder\'s positional encoding', lo=0.0, hi=10.0)
    precision: str = tunable('float32', "the decoders' matmuls while mapping: 'float32' (the paper), 'bfloat16' "
                             "(autocast; encodings, features, sums and the optimiser stay float32), or 'auto' "
                             "(bfloat16 where the device computes it natively)", 'mapping_precision')
    pool_factor: int = tunable(4, 'neighbours are precomputed for pool_factor * pixels rays per frame',
                               lo=1, hi=1000)
    # end of capture (the paper gives no numbers for the refinement: all global keyframes, a longer run)
    refine_iters: int = tunable(1500, 'iterations of the final refinement', 'refine_iters', lo=0, hi=1_000_000)
    refine_rays_per_view: int = tunable(8000, 'rays of each keyframe in the refinement\'s pool', lo=1,
                                        hi=10_000_000)
    mesh_voxel: float = tunable(0.01, 'm: TSDF voxel of the final mesh', 'mesh_voxel_m', lo=0.001, hi=1.0)
    mesh_every: int = tunable(5, 'the mesh fuses the rendered depth of every Nth frame', 'mesh_every',
                              lo=1, hi=100_000)
    quality_every: int = tunable(10, 'frames per render-quality pair (one mapped view, one held back)',
                                 'quality_every', lo=2, hi=100_000)


@dataclass
class SubmapConfig:
    translation_m: float = tunable(0.3, 'm: a new submap starts beyond this translation from its keyframe',
                                   'submap_translation_m', lo=0.0, hi=100.0)
    rotation_deg: float = tunable(20.0, 'deg: a new submap starts beyond this rotation from its keyframe',
                                  'submap_rotation_deg', lo=0.0, hi=180.0)


@dataclass
class RegistrationConfig:
    voxel: float = tunable(0.05, 'm: FPFH / RANSAC downsampling', 'fpfh_voxel_m', lo=0.001, hi=1.0)
    icp_voxel: float = tunable(0.0, 'm: voxel of a coarse ICP stage on the submap surfaces before the ICP on '
                               'every vertex (0: none, as the paper)', 'icp_voxel_m', lo=0.0, hi=1.0)
    ransac_distance: float = tunable(0.075, 'm: RANSAC inlier distance (1.5 x voxel)', lo=0.0, hi=10.0)
    ransac_iterations: int = tunable(50000, 'RANSAC iterations (the supplementary: 50K / 0.95)',
                                     'ransac_iterations', lo=1, hi=100_000_000)
    ransac_confidence: float = tunable(0.95, 'RANSAC confidence', 'ransac_confidence', lo=0.0, hi=1.0)
    edge_length: float = tunable(0.9, 'RANSAC edge-length checker similarity', lo=0.0, hi=1.0)
    icp_distance: float = tunable(0.05, 'm: epsilon of the paper\'s correspondence sets (ICP, line process)',
                                  lo=0.0, hi=10.0)
    icp_iterations: int = tunable(30, 'point-to-plane ICP iterations', lo=1, hi=100_000)
    icp_fine_iterations: int = tunable(5, 'ICP iterations on every vertex after the coarse stage (icp_voxel_m > 0)',
                                       lo=1, hi=100_000)
    min_fitness: float = tunable(0.05, 'below this a registration is degenerate (no overlap) and dropped',
                                 lo=0.0, hi=1.0)
    min_correspondences: int = tunable(100, 'fewest ICP correspondences of a kept registration', lo=1, hi=10_000_000)
    seed: int = tunable(0, 'RANSAC seed', lo=0, hi=2**31 - 1)


@dataclass
class LoopClosureConfig:
    top_k: int = tunable(4, 'BoW candidates queried per global keyframe', 'bow_top_k', lo=1, hi=1000)
    min_gap: int = tunable(2, 'a loop candidate lies at least this many submaps back', 'min_submap_gap',
                           lo=1, hi=100_000)
    prefilter: bool = tunable(False, 'the supplementary\'s loop-edge prefilter', 'prefilter')
    sigma_min: float = tunable(0.15, 'prefilter: smallest fitness of a kept edge', 'sigma_min', lo=0.0, hi=1.0)
    f_min: float = tunable(0.1, 'prefilter: smallest overlap fraction of a kept edge', 'f_min', lo=0.0, hi=1.0)
    l_min: float = tunable(0.25, 'line-process threshold of the robust pose graph', 'l_min', lo=0.0, hi=1.0)
    loop_lambda: float = tunable(5.0, 'loop-edge weight in the pose graph', 'loop_lambda', lo=0.0, hi=1e6)
    voxel_size: float = tunable(5.0 / 512, 'm: voxel of each submap\'s TSDF surface', 'tsdf_voxel_m',
                                lo=0.001, hi=1.0)
    truncation: float = tunable(0.04, 'm: TSDF truncation', 'tsdf_truncation_m', lo=0.001, hi=1.0)
    workers: int = tunable(1, 'registration worker threads', 'registration_workers', lo=1, hi=64)
    # symmetric rooms give 90/180 deg alignments with good fitness (docs/deviations.md)
    max_rotation_deg: float = tunable(30.0, 'deg: a loop edge turning this much against the current estimate '
                                      'is a mis-registration', 'loop_max_rotation_deg', lo=0.0, hi=180.0)
    registration: RegistrationConfig = section(RegistrationConfig)


@dataclass
class SlamConfig:
    preset: str = tunable('replica', 'the preset the configuration starts from: cpu, cuda, tum, replica, scannet',
                          'preset')
    device: str = tunable('cpu', 'torch device: cpu or cuda', 'device')
    seed: int = tunable(0, 'torch seed of the decoders and sampling', 'seed', lo=0, hi=2**31 - 1)
    points: PointCloudConfig = section(PointCloudConfig)
    render: RenderConfig = section(RenderConfig)
    tracking: TrackingConfig = section(TrackingConfig)
    mapping: MappingConfig = section(MappingConfig)
    submaps: SubmapConfig = section(SubmapConfig)
    loop: LoopClosureConfig = section(LoopClosureConfig)

    def apply(self, params: dict) -> 'SlamConfig':
        """Set fields from flat keys or dotted paths, typed and range-checked (ValueError naming the key).
        Keys that are no configuration key are left to the caller: one preset file configures every node,
        and each node also has its own parameters (node_runtime refuses what nobody reads)."""
        table = _table()
        sections = {path[0] for path in table.values() if len(path) > 1}
        for key, value in params.items():
            path = table.get(key)
            if path is None:
                if key.split('.', 1)[0] in sections:
                    raise ValueError(f'unknown parameter {key}')
                continue
            owner, name, meta = _leaf(self, path)
            v = coerce(key, value, getattr(owner, name))
            lo_hi = meta['range']
            if lo_hi is not None and not lo_hi[0] <= v <= lo_hi[1]:
                raise ValueError(f'parameter {key}: {v!r} is outside [{lo_hi[0]}, {lo_hi[1]}]')
            setattr(owner, name, v)
        return self

    @classmethod
    def keys(cls) -> set[str]:
        """Every key ``apply`` reads: the flat names and the dotted paths."""
        return set(_table())

    def spec(self, key: str) -> tuple:
        """(value, description, range or None) of a key, flat or dotted."""
        owner, name, meta = _leaf(self, _table()[key])
        return getattr(owner, name), meta['doc'], meta['range']

    @staticmethod
    def names() -> list[str]:
        """The name each field is declared under as a ROS parameter: its flat key, else its dotted path."""
        return [spec.metadata['key'] or '.'.join(path) for path, spec, _ in _walk(SlamConfig())]


def _leaf(cfg, path: tuple) -> tuple:
    """(owning section, field name, field metadata) of a field path."""
    *parents, name = path
    for p in parents:
        cfg = getattr(cfg, p)
    return cfg, name, next(f for f in fields(cfg) if f.name == name).metadata


def _walk(cfg, prefix=()):
    """(path, field, owning instance) of every leaf field."""
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if is_dataclass(value):
            yield from _walk(value, prefix + (f.name,))
        else:
            yield prefix + (f.name,), f, cfg


@functools.cache
def _table() -> dict[str, tuple]:
    """key (flat name and dotted path) -> field path."""
    table = {}
    for path, spec, _ in _walk(SlamConfig()):
        table['.'.join(path)] = path
        if spec.metadata['key']:
            table[spec.metadata['key']] = path
    return table


def load_preset(name: str, overrides: dict | None = None, strict: bool = False) -> SlamConfig:
    """The preset with ``overrides`` applied. ``strict``: an override that is no configuration key is an
    error (a user's ``--set``), where a node's parameters also hold its own keys."""
    unknown = sorted(set(overrides or {}) - SlamConfig.keys()) if strict else []
    if unknown:
        raise ValueError(f'unknown parameter {", ".join(unknown)} (loopy_msgs_py.slam_config lists the keys)')
    return SlamConfig().apply(preset_params(name)).apply(overrides or {})


def markdown_table() -> str:
    """docs/configuration.md: every key with its default, range, description and each preset's value."""
    from .presets import NAMES
    presets = {name: load_preset(name) for name in NAMES}
    base = SlamConfig()
    lines = ['# Configuration keys', '',
             'Generated by `python -m loopy_msgs_py.slam_config > docs/configuration.md` from '
             '`loopy_msgs_py/slam_config.py`; a test keeps the two equal. Each key is a ROS parameter of every node '
             '(`-p key:=value`), a `loopy-offline --set key=value` and a preset entry; a field without a flat '
             'name is reached by its dotted path. A preset column is blank where the preset keeps the default.', '',
             '| key | default | range | ' + ' | '.join(NAMES) + ' | meaning |',
             '|---|---|---|' + '---|' * len(NAMES) + '---|']
    for name in SlamConfig.names():
        value, doc, lo_hi = base.spec(name)
        cells = [f'`{name}`', f'`{value!r}`', '' if lo_hi is None else f'[{lo_hi[0]}, {lo_hi[1]}]']
        cells += ['' if name in ('preset',) or presets[p].spec(name)[0] == value else f'`{presets[p].spec(name)[0]!r}`'
                  for p in NAMES]
        lines.append('| ' + ' | '.join(cells + [doc.replace('|', '/')]) + ' |')
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    print(markdown_table(), end='')
