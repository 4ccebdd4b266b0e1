"""Loaders and writers: sequence folders (v1), orthophotos, trajectories, run outputs."""
