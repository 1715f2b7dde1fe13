"""NVIDIA Warp kernels of d2gslam-warp, installed as ``d2gslam_warp.kernels``.

Modules here import warp (and numpy) only, never torch or the rest of d2gslam_warp, so that the
same kernels run on CPU and CUDA and can be read on their own.
"""
