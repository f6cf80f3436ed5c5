"""Procedural indoor scenes with ground truth, rendered with Open3D's RaycastingScene."""
