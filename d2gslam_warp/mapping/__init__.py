"""Static mapping: Gaussians from RGB-D pixels, keyframe selection, keyframe optimisation."""
