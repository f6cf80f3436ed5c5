"""Loopy tracker: frame-to-model tracking against the active neural point cloud submap."""
