"""A set of Gaussians held as leaf parameter tensors, one per field, that grows and shrinks."""

import torch
from torch import Tensor


class GaussianParameters:
    """Leaf tensors (requires_grad) named by ``SHAPES``, all with the same first dimension, and
    per-Gaussian tags named by ``TAGS`` (not optimised) that follow them.

    Adding or removing Gaussians replaces the tensors, so an optimiser must be created after the
    set changes. Subclasses name the fields and their trailing shapes in ``SHAPES``, and the tags
    and the value of a Gaussian added without one in ``TAGS``: an int makes an int64 tag, a float
    a float32 one.
    """

    SHAPES: dict[str, tuple[int, ...]] = {}
    TAGS: dict[str, int | float] = {}

    def __init__(self, device: torch.device | str):
        self.device = torch.device(device)
        for field, tail in self.SHAPES.items():
            setattr(self, field, torch.zeros((0, *tail), dtype=torch.float32, device=self.device))
        for tag in self.TAGS:
            setattr(self, tag, torch.zeros(0, dtype=self.tag_dtype(tag), device=self.device))

    @classmethod
    def tag_dtype(cls, tag: str) -> torch.dtype:
        """The dtype of tag ``tag``: float32 when its ``TAGS`` value is a float, else int64."""
        return torch.float32 if isinstance(cls.TAGS[tag], float) else torch.int64

    def __len__(self) -> int:
        return getattr(self, next(iter(self.SHAPES))).shape[0]

    def parameters(self) -> dict[str, Tensor]:
        """Leaf parameter tensors by field name, for building an optimiser."""
        return {f: getattr(self, f) for f in self.SHAPES}

    def append(self, new: dict[str, Tensor]) -> None:
        """Append Gaussians given as one tensor per field ([M, *shape], any float dtype) and
        optionally per tag ([M]; a missing tag takes its ``TAGS`` value)."""
        m = None
        for field, tail in self.SHAPES.items():
            t = new[field].to(dtype=torch.float32, device=self.device)
            if t.shape[1:] != tail:
                raise ValueError(f"{field}: expected [M, {', '.join(map(str, tail))}], got {tuple(t.shape)}")
            m = t.shape[0]
            joined = torch.cat([getattr(self, field).detach(), t])
            setattr(self, field, joined.contiguous().requires_grad_(True))
        for tag, missing in self.TAGS.items():
            t = new[tag] if tag in new else torch.full((m,), missing)
            setattr(self, tag, torch.cat([getattr(self, tag), t.to(dtype=self.tag_dtype(tag), device=self.device)]))

    def keep(self, mask: Tensor) -> int:
        """Keep only the Gaussians where ``mask`` [N] bool is True; returns how many were removed."""
        removed = int((~mask).sum())
        for field in self.SHAPES:
            setattr(self, field, getattr(self, field).detach()[mask].contiguous().requires_grad_(True))
        for tag in self.TAGS:
            setattr(self, tag, getattr(self, tag)[mask])
        return removed

    def take(self, mask: Tensor) -> dict[str, Tensor]:
        """Remove the Gaussians where ``mask`` [N] bool is True and return their (detached) fields
        and tags."""
        taken = {field: getattr(self, field).detach()[mask] for field in (*self.SHAPES, *self.TAGS)}
        self.keep(~mask)
        return taken

    def state_dict(self) -> dict[str, Tensor]:
        """Every field and tag, detached (checkpoints)."""
        return {name: getattr(self, name).detach() for name in (*self.SHAPES, *self.TAGS)}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        """Take copies of ``state``'s fields and tags (on this map's device): optimising the map
        leaves ``state``, and any map it came from, unchanged."""
        for field in self.SHAPES:
            setattr(self, field, state[field].to(self.device, copy=True).contiguous().requires_grad_(True))
        for tag in self.TAGS:
            setattr(self, tag, state[tag].to(self.device, copy=True))
