"""The MuJoCo world as the tool a UR controller twin moves (``ToolMotion``), in real time.

``URControllerTwin`` calls ``step`` once per controller period from its clock thread; each
call advances the physics by that period, so the world keeps the wall clock's time as a robot
does and the client's servo and move commands act on it as they arrive. ``lock`` orders those
steps against other readers of the world (the GelSight stream renders from it between steps).

Frames: the UR base frame is the world frame. The world's tool is the held object's tip;
the robot's flange sits at ``T_flange_tip`` behind it (the gripper and the grasp). The
controller reports and moves the TCP its client set with ``setTcp``, as a UR does: with the
true flange -> tip offset set, that TCP is the tip.
"""

from __future__ import annotations

import logging
import threading

import numpy as np
from numpy.typing import NDArray

from estac.core.frames import invert, matrix_to_ur_pose, ur_pose_to_matrix
from estac.models.sim_arm import SETTLE_TIMEOUT_S, arrived
from estac.models.ur_tool import LinearMove, finite_pose
from estac.models.world import SimWorld

log = logging.getLogger(__name__)


class WorldTool:
    """A ``ToolMotion`` whose tool is the tip held in ``world``, ``T_flange_tip`` from the
    flange. Moves run at their speed; after the interpolation the move waits (at most
    ``SETTLE_TIMEOUT_S``) for the world's servo to arrive, as moveL returns on arrival."""

    def __init__(self, world: SimWorld, T_flange_tip: NDArray) -> None:
        self.world = world
        self.lock = threading.RLock()
        self._T_tip_flange = invert(np.asarray(T_flange_tip, dtype=float))
        self._T_flange_tip = np.asarray(T_flange_tip, dtype=float)
        self._T_flange_tcp = np.eye(4)  # what setTcp configured: the flange until told
        self._move: LinearMove | None = None
        self._settle_s = 0.0

    def _T_base_tcp(self) -> NDArray:
        return self.world.tcp_matrix() @ self._T_tip_flange @ self._T_flange_tcp

    def _tip_at(self, T_base_tcp: NDArray) -> NDArray:
        return T_base_tcp @ invert(self._T_flange_tcp) @ self._T_flange_tip

    def tcp_pose(self) -> NDArray:
        with self.lock:
            return matrix_to_ur_pose(self._T_base_tcp())

    def servo(self, pose: NDArray) -> None:
        T_target = ur_pose_to_matrix(finite_pose("pose", pose))
        with self.lock:
            self._move = None
            self.world.set_tool_target(self._tip_at(T_target))

    def move_to(self, pose: NDArray, speed_m_s: float) -> None:
        T_goal = ur_pose_to_matrix(finite_pose("pose", pose))
        with self.lock:
            self._move = LinearMove.at_speed(self._T_base_tcp(), T_goal, speed_m_s)
            self._settle_s = 0.0

    def is_moving(self) -> bool:
        with self.lock:
            return self._move is not None

    def stop(self) -> None:
        with self.lock:
            self._move = None
            self.world.stop_tool()

    def set_tcp(self, offset: NDArray) -> None:
        T_flange_tcp = ur_pose_to_matrix(finite_pose("offset", offset))
        with self.lock:
            self._T_flange_tcp = T_flange_tcp
            self._move = None
            self.world.stop_tool()

    def step(self, dt_s: float) -> None:
        with self.lock:
            move = self._move
            if move is not None:
                if not move.done:
                    self.world.set_tool_target(self._tip_at(move.advance(dt_s)))
                elif arrived(self._T_base_tcp(), move.T_goal):
                    self._move = None
                else:
                    self._settle_s += dt_s
                    if self._settle_s > SETTLE_TIMEOUT_S:
                        log.warning("twin: a move did not arrive in %.1f s", SETTLE_TIMEOUT_S)
                        self._move = None
            self.world.advance(dt_s)
