width: 320
height: 240
fx: 261.09626994060636
fy: 261.09626994060636
cx: 159.5
cy: 119.5
distortion: []
distortion_model: plumb_bob
