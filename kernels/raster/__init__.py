"""Tile-based Gaussian rasterisation kernels: per-Gaussian preparation, binning, compositing.

The maths is specified in ``d2gslam_warp/render/types.py``; these kernels implement it for
float32 on CPU and CUDA alike.
"""
