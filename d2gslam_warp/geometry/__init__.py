"""Geometry on torch: rotations, rigid transforms, cameras, motion models."""
