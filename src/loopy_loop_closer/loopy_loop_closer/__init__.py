"""Loopy loop closer: bag-of-words place recognition, submap registration, robust pose graph optimization."""
