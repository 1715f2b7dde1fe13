# TUM RGB-D sequences (rgbd_dataset_freiburg{1,2,3}_*): intrinsics come from the folder name.
data:
  format: tum
  depth_scale: 5000.0
  max_dt: 0.02
