"""Tactile sensing: GelSight Mini frames -> homography tracker -> strain in pixels."""

if __name__ != "estac.tactile":
    raise ImportError("import estac.tactile: tactile/ is not a top-level package")
