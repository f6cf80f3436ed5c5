"""Loopy graph contract: topics, QoS, DDS profile, message conversions, time sync; plus datasets, synthetic scenes, bag tools and evaluation."""
