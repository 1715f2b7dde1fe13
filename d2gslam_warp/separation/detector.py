"""Dynamic detector (paper Sec. 3.B): large connected regions of geometric inconsistency.

The geometry-consistency residual R_g is binarised; its connected components larger than
``sigma_d`` pixels mean the frame holds moving content. The paper's sigma_d = 400 px is for
640x480 images; ``d2gslam_warp.resolution.area_at_resolution`` scales it to other sizes.
"""

from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.separation.components import Components, connected_components
from d2gslam_warp.separation.residuals import Residual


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
    """Binarise |R_g| at ``threshold`` metres (valid pixels only) and keep components of more than
    ``min_area`` pixels."""
    components = connected_components(r_g.valid & (r_g.value.abs() > threshold), connectivity, measure=False)
    return Detection(components, components.area > min_area)
