"""The camera stage: RGB-D sources, segmentation, 6-DoF pose estimation, start pose."""

if __name__ != "estac.perception":
    raise ImportError("import estac.perception: perception/ is not a top-level package")
