"""File formats: trajectories, run directories, exports."""
