"""Gaussian maps: the static 3D set (and, later, the dynamic 4D set) as optimisable torch tensors."""
