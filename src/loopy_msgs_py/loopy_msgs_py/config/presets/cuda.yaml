# Loopy preset "cuda": the paper's budgets (supp. Table, TUM-RGBD: a real RGB-D camera) for a machine with an
# NVIDIA GPU. Not yet measured on one (docs/deviations.md 37). Without a GPU the nodes log an error and run it
# on the CPU, at 15 to 90 s per frame: use `cpu` there.
/**:
  ros__parameters:
    device: cuda
    lambda_t: 0.5
    lambda_m: 0.1
    loop_lambda: 5.0
    mesh_voxel_m: 0.01
    mesh_every: 5
    preset: cuda
    map_every: 2
    keyframe_every: 10
    mapping_window: 10
    tracking_iters: 200
    mapping_iters: 150
    mapping_first_iters: 1500
    tracking_pixels: 5000
    tracking_pixel_sampling: gradient
    tracking_gradient_pool: 75000
    mapping_pixels: 10000
    submap_translation_m: 0.45
    submap_rotation_deg: 30.0
    bow_top_k: 1
    min_submap_gap: 3
    prefilter: true
    sigma_min: 0.15
    f_min: 0.1
    l_min: 0.1
    # not the paper's: the start of each frame's solve (deviation 16; constant velocity lost track at
    # frame 45 of the bundled bag with 40 iterations, and real cameras turn fast)
    tracking_init: odometry
    odometry_method: model
