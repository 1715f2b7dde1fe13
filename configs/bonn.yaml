# Bonn RGB-D Dynamic sequences (rgbd_bonn_*): Bonn's camera and ground-truth correction.
data:
  format: bonn
  depth_scale: 5000.0
  max_dt: 0.02
