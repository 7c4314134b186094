"""Tactile sensing: GelSight Mini frames -> homography tracker -> strain in pixels."""
