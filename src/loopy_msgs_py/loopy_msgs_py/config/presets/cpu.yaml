# Loopy preset "cpu": budgets reduced for 2 CPU cores (see docs/deviations.md).
/**:
  ros__parameters:
    lambda_t: 0.5
    lambda_m: 0.1
    loop_lambda: 5.0
    mesh_voxel_m: 0.02
    mesh_every: 10
    quality_every: 30
    refine_iters: 150
    preset: cpu
    map_every: 5
    keyframe_every: 5
    mapping_window: 6
    tracking_init: odometry
    tracking_mode: odometry
    odometry_method: model
    tracking_solver: gauss_newton
    tracking_iters: 3
    lockstep_model_lag: 4
    tracking_lr: 0.001
    tracking_lr_trans: 0.001
    mapping_iters: 30
    mapping_first_iters: 150
    tracking_pixels: 1000
    tracking_pixel_sampling: gradient
    tracking_gradient_pool: 20000
    mapping_pixels: 2000
    color_hidden: 32
    submap_translation_m: 0.3
    submap_rotation_deg: 20.0
    bow_top_k: 1
    icp_voxel_m: 0.02
    min_submap_gap: 2
    prefilter: false
    sigma_min: 0.15
    f_min: 0.1
    l_min: 0.25
