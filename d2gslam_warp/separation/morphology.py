"""Morphology with square windows on [H, W] bool masks (torch max pooling, any device)."""

import torch.nn.functional as F
from torch import Tensor


def dilate(mask: Tensor, radius: int) -> Tensor:
    """[H, W] bool ``mask`` grown by a (2 radius + 1) square."""
    if radius <= 0:
        return mask
    grown = F.max_pool2d(mask[None, None].float(), 2 * radius + 1, stride=1, padding=radius)
    return grown[0, 0] > 0


def eroded(mask: Tensor, radius: int) -> Tensor:
    """[H, W] bool the pixels of ``mask`` [H, W] bool whose (2 radius + 1) square neighbourhood lies
    in it (pixels off the image count as in it)."""
    return ~dilate(~mask, radius)


def opened(mask: Tensor, radius: int) -> Tensor:
    """[H, W] bool ``mask`` opened by a (2 radius + 1) square: eroded, then dilated; what is
    narrower than the square goes, the rest keeps its outline (up to the square's corners)."""
    if radius <= 0:
        return mask
    return dilate(eroded(mask, radius), radius)
