"""Every catalogue object in the MuJoCo world: builds, steps, renders, no NaN; inserts when
pushed straight along the axis; is blocked when started 2 mm off (the hole is real).

The paper's five ids run as their parametric stand-ins (convex by construction, fast); the
AutoMate mesh versions need a CoACD decomposition (~30 s each, cached) and are opt-in (slow).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from control.frames import matrix_to_ur_pose
from models.catalogue import PAPER_IDS, InsertionObject, find_assets_dir, get_object
from models.parametric import stand_in
from models.scene import GraspCompliance, SceneConfig
from models.sim_arm import SimArm
from models.world import SimWorld

OFFSET_M = 0.002
DEPTH_TOLERANCE_M = 5e-4  # the paper's success criterion


def _pushed(obj: InsertionObject, lateral_m: float, compliance: GraspCompliance) -> SimWorld:
    """Tool from 2 mm above the mouth straight down to full depth (no wiggle), then settle."""
    world = SimWorld(obj, scene_config=SceneConfig(compliance=compliance))
    arm = SimArm(world)
    arm.connect()
    T = world.T_world_opening.copy()
    T[:3, 3] += lateral_m * T[:3, 0] + 0.002 * T[:3, 2]
    arm.move_to(matrix_to_ur_pose(T), 0.05)
    T[:3, 3] -= (0.002 + obj.depth_m) * T[:3, 2]
    arm.move_to(matrix_to_ur_pose(T), 0.01)
    world.advance(0.3)
    assert np.isfinite(world.data.qpos).all()
    return world


def _check_builds_steps_renders(obj: InsertionObject) -> None:
    world = SimWorld(obj)
    world.advance(0.1)
    assert np.isfinite(world.data.qpos).all() and np.isfinite(world.data.qvel).all()
    with mujoco.Renderer(world.model, 48, 64) as renderer:
        camera = mujoco.MjvCamera()
        camera.lookat[:] = world.T_world_opening[:3, 3]
        camera.distance, camera.elevation = 0.3, -35.0
        renderer.update_scene(world.data, camera)
        assert renderer.render().std() > 5


def _check_inserts_aligned(obj: InsertionObject) -> None:
    truth = _pushed(obj, 0.0, GraspCompliance()).ground_truth()
    # gravity sags a heavy part a little below the TCP on the 3 N/mm gel
    assert truth.insertion_depth_m == pytest.approx(obj.depth_m, abs=DEPTH_TOLERANCE_M)
    assert truth.max_penetration_m < 1e-4


def _check_blocked_off_axis(obj: InsertionObject) -> None:
    truth = _pushed(obj, OFFSET_M, GraspCompliance.rotation_locked()).ground_truth()
    assert truth.insertion_depth_m < 0.25 * obj.depth_m
    assert truth.contact_force_n > 5.0


@pytest.fixture(scope="module", params=PAPER_IDS)
def stand_in_object(request: pytest.FixtureRequest) -> InsertionObject:
    return stand_in(request.param)


def test_stand_in_builds_steps_and_renders(stand_in_object: InsertionObject) -> None:
    _check_builds_steps_renders(stand_in_object)


def test_stand_in_inserts_when_aligned(stand_in_object: InsertionObject) -> None:
    _check_inserts_aligned(stand_in_object)


def test_stand_in_is_blocked_two_mm_off(stand_in_object: InsertionObject) -> None:
    _check_blocked_off_axis(stand_in_object)


@pytest.mark.slow
@pytest.mark.skipif(find_assets_dir() is None, reason="AutoMate meshes not found")
@pytest.mark.parametrize("object_id", PAPER_IDS)
def test_automate_mesh_object_in_the_world(object_id: str) -> None:
    obj = get_object(object_id)
    _check_builds_steps_renders(obj)
    _check_inserts_aligned(obj)
    _check_blocked_off_axis(obj)
