"""The camera stage: RGB-D sources, segmentation, 6-DoF pose estimation, start pose."""
