"""The insertion loop runs unchanged in the MuJoCo twin: SimArm + SimGelSight + the real tracker.

The ESC sees only what the devices report (measured TCP, strain from rendered gel images);
the world's ground truth only judges. 25 s of simulated time keeps this test ~10 s.
"""

from __future__ import annotations

import numpy as np

from estac.control.insertion import InsertionConfig, run_insertion
from estac.control.safety import SafetyConfig, StopReason
from estac.core.frames import TaskFrame


def test_wiggles_an_offset_chamfered_pin_into_its_block():
    from estac.models.parametric import stand_in
    from estac.models.sim_arm import SimArm
    from estac.models.sim_gelsight import SimGelSight
    from estac.models.world import SimWorld

    obj = stand_in("00015", chamfer_mm=1.0)
    T_world_opening = np.asarray(obj.T_target_opening, dtype=float)
    T_world_tcp = T_world_opening.copy()
    T_world_tcp[:3, 3] += 0.001 * T_world_opening[:3, 0] + 0.0005 * T_world_opening[:3, 2]
    world = SimWorld(obj, T_world_tcp=T_world_tcp)  # 1 mm off, 0.5 mm above the mouth
    start = world.ground_truth()
    arm, gel = SimArm(world), SimGelSight(world)
    with arm, gel:
        frame = TaskFrame.from_opening(world.T_world_opening, arm.tcp_pose())
        config = InsertionConfig(
            obj.depth_m, safety=SafetyConfig.for_depth(obj.depth_m), timeout_s=25.0
        )
        result = run_insertion(arm, gel, config, frame)
    end = world.ground_truth()
    assert result.reason is StopReason.TIMEOUT  # no safety stop on the way
    assert start.lateral_error_m > 0.0009 and end.lateral_error_m < 0.0007
    assert end.insertion_depth_m > 0.001  # inside the bore, past the chamfer
    assert np.nanmax(result.y_measured_m) > 0.0015
