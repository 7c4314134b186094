"""The insertion loop runs unchanged in the MuJoCo twin: SimArm + SimGelSight + the real tracker.

The ESC sees only what the devices report (measured TCP, strain from rendered gel images);
the world's ground truth only judges.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from estac.control.insertion import InsertionConfig, InsertionResult, run_insertion
from estac.control.safety import SafetyConfig, StopReason
from estac.core.frames import TaskFrame
from estac.core.strain_limits import PAPER_STRAIN_LIMITS
from estac.models.catalogue import InsertionObject


def _insert_in_the_twin(obj: InsertionObject, T_world_tcp: NDArray, timeout_s: float):
    """(ground truth before, ground truth after, the loop's result) of one ESC run."""
    from estac.models.sim_arm import SimArm
    from estac.models.sim_gelsight import SimGelSight
    from estac.models.world import SimWorld

    world = SimWorld(obj, T_world_tcp=T_world_tcp)
    start = world.ground_truth()
    arm, gel = SimArm(world), SimGelSight(world)
    with arm, gel:
        frame = TaskFrame.from_opening(world.T_world_opening, arm.tcp_pose())
        config = InsertionConfig(
            obj.depth_m, safety=SafetyConfig.for_depth(obj.depth_m), timeout_s=timeout_s
        )
        result: InsertionResult = run_insertion(arm, gel, config, frame)
    return start, world.ground_truth(), result


def test_wiggles_an_offset_chamfered_pin_into_its_block():
    """25 simulated seconds (about 10 s here) from 1 mm off: into the bore, no safety stop."""
    from estac.models.parametric import stand_in

    obj = stand_in("00015", chamfer_mm=1.0)
    T_world_opening = np.asarray(obj.T_target_opening, dtype=float)
    T_world_tcp = T_world_opening.copy()
    T_world_tcp[:3, 3] += 0.001 * T_world_opening[:3, 0] + 0.0005 * T_world_opening[:3, 2]
    start, end, result = _insert_in_the_twin(obj, T_world_tcp, timeout_s=25.0)  # 1 mm off
    assert result.reason is StopReason.TIMEOUT  # no safety stop on the way
    assert start.lateral_error_m > 0.0009 and end.lateral_error_m < 0.0007
    assert end.insertion_depth_m > 0.001  # inside the bore, past the chamfer
    assert np.nanmax(result.y_measured_m) > 0.0015


def test_inserts_a_lock_on_the_strain_tracked_from_rendered_gel_images():
    """L4 from an aligned start: SimArm's measured TCP and SimGelSight's rendered frames
    through the real ``StrainEstimator`` are all the loop sees; ground truth only judges."""
    from estac.models.catalogue import get_object

    obj = get_object("L4")  # parametric: a disc-detainer lock, 20 mm deep
    T_world_tcp = np.asarray(obj.T_target_opening, dtype=float)
    start, end, result = _insert_in_the_twin(obj, T_world_tcp, timeout_s=200.0)
    assert abs(start.insertion_depth_m) < 1e-4 and start.lateral_error_m < 1e-4  # at the mouth
    assert result.reason is StopReason.SUCCESS and result.success
    assert end.insertion_depth_m > obj.depth_m - 0.0015 and end.lateral_error_m < 0.001
    assert abs(result.y_measured_m[-1] - end.insertion_depth_m) < 0.001  # measured = true
    # the key touched the keyway on the way in: the tracker read strain above the deadband,
    # and never near the abort
    limits = PAPER_STRAIN_LIMITS
    assert limits.deadband_px < np.nanmax(result.strain_px) < limits.abort_px
