# Loopy preset "scannet". Values from the paper (Sec. 4 implementation details, supp. Table) unless marked.
/**:
  ros__parameters:
    lambda_t: 0.5
    lambda_m: 0.1
    loop_lambda: 5.0
    mesh_voxel_m: 0.01
    mesh_every: 5
    preset: scannet
    map_every: 5
    keyframe_every: 10
    mapping_window: 20
    tracking_iters: 100
    mapping_iters: 300
    mapping_first_iters: 1500
    tracking_pixels: 5000
    tracking_pixel_sampling: gradient
    tracking_gradient_pool: 75000
    mapping_pixels: 10000
    submap_translation_m: 0.3
    submap_rotation_deg: 20.0
    bow_top_k: 1
    min_submap_gap: 2
    prefilter: true
    sigma_min: 0.15
    f_min: 0.1
    l_min: 0.25
