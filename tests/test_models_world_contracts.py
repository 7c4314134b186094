"""The simulated arm and tactile sensor pass the same contract suites as the hardware."""

from __future__ import annotations

import pytest
from contracts import ArmContract, TactileSensorContract
from test_models_world import peg_in_hole

from estac.models.sim_arm import SimArm
from estac.models.sim_gelsight import SimGelSight
from estac.models.world import SimWorld


def _world() -> SimWorld:
    obj, pieces = peg_in_hole()
    return SimWorld(obj, pieces)


class TestSimArmContract(ArmContract):
    @pytest.fixture
    def arm(self) -> SimArm:
        return SimArm(_world())


class TestSimGelSightContract(TactileSensorContract):
    @pytest.fixture
    def sensor(self) -> SimGelSight:
        return SimGelSight(_world())
