"""Loopy mapper: neural point cloud submaps, mapping, loop-closure corrections, fusion and meshing."""
