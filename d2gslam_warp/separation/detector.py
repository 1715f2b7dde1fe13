"""Dynamic detector (paper Sec. 3.B): large connected regions of geometric inconsistency.

The geometry-consistency residual R_g is binarised; its connected components larger than
``sigma_d`` pixels mean the frame holds moving content. The paper's sigma_d = 400 px is for
640x480 images; :func:`area_at_resolution` scales such an area to other image sizes.
"""

from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.separation.components import Components, connected_components
from d2gslam_warp.separation.residuals import Residual

REFERENCE_PIXELS = 640 * 480
"""Image area at which pixel areas such as sigma_d are given."""


def area_at_resolution(area_640: float, width: int, height: int) -> int:
    """A pixel area given for 640x480, scaled with the image area (at least 1 pixel)."""
    return max(1, round(area_640 * width * height / REFERENCE_PIXELS))


@dataclass
class Detection:
    """The detector's view of one frame.

    Attributes:
        components: connected components of the binarised R_g.
        dynamic: [K] bool components larger than the area threshold.
    """

    components: Components
    dynamic: Tensor

    @property
    def has_dynamic(self) -> bool:
        """Whether the frame holds moving content."""
        return bool(self.dynamic.any())

    def mask(self) -> Tensor:
        """[H, W] bool union of the dynamic components."""
        keep = torch.cat([torch.zeros(1, dtype=torch.bool, device=self.dynamic.device), self.dynamic])
        return keep[self.components.labels.long()]


def detect_dynamic(r_g: Residual, threshold: float, min_area: int, connectivity: int = 8) -> Detection:
    """Binarise R_g at ``threshold`` metres (valid pixels only) and keep components of more than
    ``min_area`` pixels."""
    components = connected_components(r_g.valid & (r_g.value > threshold), connectivity)
    return Detection(components, components.area > min_area)
