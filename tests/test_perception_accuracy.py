"""Issue 5's accuracy targets on a few protocol samples per catalogue target (opt-in: slow).

The full figures come from ``estac-pose-eval --samples 100`` (see the camera-stage report);
this is the quick regression guard: median te <= 1 mm and re <= 1 deg, and every sample but
one inside the ESC's basin.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from estac.models.catalogue import LOCK_IDS, PAPER_IDS, get_object
from estac.perception.pose import IcpPoseEstimator
from estac.perception.segmentation import DepthSegmenter
from estac.pipeline.pose_eval import evaluate, sim_samples, surface_points, target_symmetry

SAMPLES = 10


@pytest.mark.slow
@pytest.mark.parametrize("object_id", [*PAPER_IDS, *LOCK_IDS])
def test_accuracy_targets(object_id):
    obj = get_object(object_id)
    symmetry = target_symmetry(obj)
    obj = dataclasses.replace(obj, symmetry=symmetry)
    results, _ = evaluate(sim_samples(obj, SAMPLES, seed=11), obj, IcpPoseEstimator(),
                          DepthSegmenter(), symmetry, surface_points(obj.target_mesh, 5000, 0))
    assert np.median([r.te_mm for r in results]) <= 1.0
    assert np.median([r.re_deg for r in results]) <= 1.0
    assert sum(r.within_basin for r in results) >= SAMPLES - 1
