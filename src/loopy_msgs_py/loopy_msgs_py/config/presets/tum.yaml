# Loopy preset "tum". Values from the paper (Sec. 4 implementation details, supp. Table) unless marked.
/**:
  ros__parameters:
    lambda_t: 0.5
    lambda_m: 0.1
    loop_lambda: 5.0
    mesh_voxel_m: 0.01
    mesh_every: 5
    preset: tum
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
