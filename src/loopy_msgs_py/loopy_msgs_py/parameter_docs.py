"""What each node's own parameter means, for its ParameterDescriptor (``ros2 param describe``); configuration
keys (presets, ``section.field``) are described by loopy_msgs_py.slam_config, where they are declared. Ranges where
a value outside one is a mistake."""
from __future__ import annotations

DESCRIPTIONS = {
    'threads': 'torch intra-op threads of this process',
    'output_dir': 'where the node saves on shutdown ("" = nowhere)',
    'color_topic': 'colour image topic (sensor_msgs/Image, or its /compressed twin)',
    'depth_topic': 'depth image topic registered to colour (16UC1 mm or 32FC1 m)',
    'camera_info_topic': 'colour camera_info topic',
    'image_transport': 'raw, or compressed (reads <topic>/compressed and <depth>/compressedDepth)',
    'input_qos': 'camera input QoS: sensor, reliable or latched',
    'sync_slop': 's: most colour/depth stamp difference that still pairs',
    'lockstep': 'track every frame in order and ack it (bag regression) instead of the newest only',
    'ack_topic': 'lockstep: where the tracker acks each frame for the player',
    'model_timeout': 's: lockstep wait for the model of the last mapped frame',
    'path_period': 's: most time between /loopy/path messages while tracking (0 = every frame; a loop-closure '
                   'correction publishes it at once)',
    'map_frame': 'TF frame of the map (z-up)',
    'odom_frame': 'TF frame of the continuous tracking',
    'base_frame': 'TF frame of the robot base',
    'camera_frame': 'TF frame of the camera ("" = the colour image header.frame_id)',
    'base_to_camera': 'extrinsic base -> camera: x, y, z, qx, qy, qz, qw',
    'publish_tf': 'publish /tf and /tf_static (may change at run time)',
    'odom_topic': 'nav_msgs/Odometry of the base from another source, the motion prior ("" = none)',
    'odom_max_gap_s': 's: odometry samples further apart or older than this are stale (may change at run time)',
    'initial_pose_topic': 'PoseWithCovarianceStamped: the base start pose in map, before the first frame ("" = none)',
    'max_pending_frames': 'frames waiting for their pose before the oldest are dropped',
    'save_dir': 'where save_map and shutdown write (default output_dir/mapper)',
    'finalize_threads': 'torch threads during finalize',
    'checkpoint_dir': 'tracker and mapper: the checkpoint they write as they go and resume from after a restart '
                      '(default output_dir/tracker/checkpoint, save_dir/checkpoint; "" = none)',
    'state_dir': 'where the loop closer keeps its state to resume after a restart (default output_dir/loop_closer)',
    'vocabulary': 'bag-of-words vocabulary file (npz, or DBoW2 text such as ORBvoc.txt)',
}

RANGES = {
    'threads': (1, 256), 'finalize_threads': (1, 256), 'sync_slop': (0.0, 1.0),
    'model_timeout': (0.0, 86400.0), 'path_period': (0.0, 3600.0), 'odom_max_gap_s': (0.0, 10.0), 'max_pending_frames': (1, 100000),
}
