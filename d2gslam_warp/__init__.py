"""d2gslam-warp: D2GSLAM dense RGB-D SLAM for dynamic scenes on NVIDIA Warp kernels.

Conventions used throughout the package:

* Poses are 4x4 homogeneous matrices named by their frames: ``T_wc`` maps camera
  coordinates to world coordinates (camera-to-world), ``T_cw`` is its inverse.
* Camera frame: x right, y down, z forward (OpenCV / TUM); depth is the z coordinate in metres.
* Pixel (u, v) = (column, row); pixel centres lie at integer coordinates.
* Quaternions are (w, x, y, z) inside the package; TUM files store (x, y, z, w) and are converted
  at the file boundary.
* Twists in se(3) are (rho, phi): translation part first, rotation part second.
"""

__version__ = "0.1.0"
