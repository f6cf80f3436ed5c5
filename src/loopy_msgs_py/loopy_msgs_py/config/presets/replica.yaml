# Loopy preset "replica". Values from the paper (Sec. 4 implementation details, supp. Table) unless marked.
/**:
  ros__parameters:
    lambda_t: 0.5
    lambda_m: 0.1
    loop_lambda: 5.0
    mesh_voxel_m: 0.01
    mesh_every: 5
    preset: replica
    map_every: 5
    keyframe_every: 5
    mapping_window: 12
    tracking_iters: 40
    mapping_iters: 300
    mapping_first_iters: 1500
    tracking_pixels: 1500
    tracking_pixel_sampling: uniform
    mapping_pixels: 5000
    submap_translation_m: 0.3
    submap_rotation_deg: 20.0
    bow_top_k: 4
    min_submap_gap: 2
    prefilter: false
    sigma_min: 0.15
    f_min: 0.1
    l_min: 0.25
