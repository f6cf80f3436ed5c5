generator: loopy_msgs_py.synthetic
frames: 300
width: 320
height: 240
fov_x_deg: 63.0
fps: 30.0
seed: 0
noise: true
