# Output of `d2gslam generate synthetic` or `d2gslam generate insert`: TUM layout with
# intrinsics.json and ground-truth motion masks (masks.txt).
data:
  format: tum
  depth_scale: 5000.0
  max_dt: 0.005
