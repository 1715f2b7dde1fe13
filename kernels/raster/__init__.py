"""Tile-based Gaussian rasterisation kernels: per-Gaussian preparation, binning, compositing.

The maths is specified in ``d2gslam_warp/render/types.py``; these kernels implement it for
float32 on CPU and CUDA alike, with the numbers of ``constants.py`` (which the dense torch
reference imports too) and the tile layout of ``tiles.py``.
"""
