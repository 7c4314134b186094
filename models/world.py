"""The simulated insertion world: one MuJoCo model stepped in simulated time.

``SimWorld`` owns the model and its data and is shared by the simulated devices
(``estac.models.sim_arm.SimArm``, ``estac.models.sim_gelsight.SimGelSight``,
``estac.models.sim_camera``): the
arm sets the tool's target, the tactile sensor advances time frame by frame. The tool is a
mocap body moved like UR servoL (:func:`servo_step`: first-order tracking with speed and
acceleration limits, updated every ``ServoConfig.control_period_s``); the held object follows
it through the gel compliance of ``estac.models.scene``, so contact forces and gel slip come from
the physics.

What the devices may see: the tool (TCP) pose and the head's pose relative to the pads (what
the gel camera images). Everything else (object pose, depth, contact force) is ground truth,
available only through :meth:`SimWorld.ground_truth`, for judging.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray

from estac.core.frames import invert, transform
from estac.models.catalogue import Grasp, InsertionObject
from estac.models.scene import (
    FINGER_BODY,
    HELD_BODY,
    TOOL_BODY,
    ConvexPieces,
    SceneConfig,
    build_scene,
    quat_wxyz,
)

log = logging.getLogger(__name__)

HISTORY_LENGTH = 1024  # head-offset samples kept (about 8 s at 125 Hz) for delayed sensors


@dataclass(frozen=True)
class ServoConfig:
    """How the tool follows servo targets (UR servoL with lookahead ~0.06 s, gain ~100)."""

    # how often the tool pose is updated: a UR10's (CB-series) controller runs at 125 Hz, and
    # the paper's servoL commands were for 1/125 s (docs/simulation.md)
    control_period_s: float = 0.008
    tracking_time_constant_s: float = 0.03  # first-order lag towards the target
    max_speed_m_s: float = 0.25
    max_angular_speed_rad_s: float = 1.0
    max_acceleration_m_s2: float = 2.0
    max_angular_acceleration_rad_s2: float = 8.0

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not value > 0:
                raise ValueError(f"ServoConfig.{name} must be > 0, got {value}")


@dataclass(frozen=True)
class GroundTruth:
    """The true state, for judging only (no device reports any of it)."""

    t_s: float
    T_world_tip: NDArray  # the held object's actual tip frame (the TCP with a rigid grasp)
    T_opening_tip: NDArray  # the same, in the frame of the nearest opening (or twin opening)
    insertion_depth_m: float  # how far the tip is below the opening's mouth (-z_opening)
    lateral_error_m: float  # tip distance from the insertion axis
    contact_force_n: float  # total normal force between the held part and the world
    max_penetration_m: float  # deepest contact of the held part (0 when none)
    T_pad_head: NDArray = field(repr=False)  # the head's offset from its rest pose on the pads


def _limited(x: float, y: float, z: float, limit: float) -> tuple[float, float, float]:
    """(x, y, z) scaled down to norm ``limit`` if longer."""
    norm = math.sqrt(x * x + y * y + z * z)
    if norm <= limit:
        return x, y, z
    scale = limit / norm
    return x * scale, y * scale, z * scale


def _track(
    error: list[float],
    vel: list[float],
    max_speed: float,
    max_accel: float,
    time_constant_s: float,
    dt_s: float,
) -> tuple[float, float, float]:
    """The next velocity (3) towards ``error`` (3): see :func:`servo_step`."""
    ex, ey, ez = error
    cap = min(max_speed, math.sqrt(2.0 * max_accel * math.sqrt(ex * ex + ey * ey + ez * ez)))
    dx, dy, dz = _limited(ex / time_constant_s, ey / time_constant_s, ez / time_constant_s, cap)
    vx, vy, vz = vel
    ax, ay, az = _limited(dx - vx, dy - vy, dz - vz, max_accel * dt_s)
    return vx + ax, vy + ay, vz + az


def servo_step(
    pos: NDArray,
    quat: NDArray,
    vel: NDArray,
    pos_target: NDArray,
    quat_target: NDArray,
    dt_s: float,
    config: ServoConfig,
) -> tuple[NDArray, NDArray, NDArray]:
    """One tool update towards a target: returns the new (pos, quat wxyz, vel).

    ``vel`` is (6,): linear velocity in the world frame, angular velocity in the tool frame.
    The desired velocity is the error over the time constant, capped by the speed limit and by
    the speed from which the acceleration limit can still stop at the target; the velocity
    then moves towards it by at most the acceleration limit times ``dt_s``.

    Plain floats rather than 3-vectors: this runs every control period, and numpy's per-call
    overhead on such small arrays made it cost a third as much as the physics step.
    """
    rotation_error = np.empty(3)
    mujoco.mju_subQuat(rotation_error, quat_target, quat)
    old_vel = vel.tolist()
    px, py, pz = pos.tolist()
    tx, ty, tz = pos_target.tolist()
    tau = config.tracking_time_constant_s
    vx, vy, vz = _track(
        (tx - px, ty - py, tz - pz), old_vel[:3], config.max_speed_m_s,
        config.max_acceleration_m_s2, tau, dt_s,
    )  # fmt: skip
    angular = np.array(_track(
        rotation_error.tolist(), old_vel[3:], config.max_angular_speed_rad_s,
        config.max_angular_acceleration_rad_s2, tau, dt_s,
    ))  # fmt: skip
    new_quat = np.array(quat, dtype=float)
    mujoco.mju_quatIntegrate(new_quat, angular, dt_s)
    new_pos = np.array([px + vx * dt_s, py + vy * dt_s, pz + vz * dt_s])
    return new_pos, new_quat, np.array([vx, vy, vz, *angular.tolist()])


class SimWorld:
    """The MuJoCo insertion scene with a servo-driven tool; time advances only when asked."""

    def __init__(
        self,
        obj: InsertionObject,
        pieces: ConvexPieces | None = None,
        *,
        T_world_target: NDArray | None = None,
        T_world_tcp: NDArray | None = None,
        grasp: Grasp | None = None,
        scene_config: SceneConfig | None = None,
        servo_config: ServoConfig | None = None,
    ) -> None:
        """A world for ``obj``; ``pieces`` default to ``estac.models.collision.collision_geometry``
        (the object's own convex pieces, or its cached convex decomposition).

        ``T_world_tcp`` (the start tool pose) defaults to 20 mm above the opening, aligned;
        ``grasp`` to the catalogue's.
        """
        self.obj = obj
        self.T_world_target = np.eye(4) if T_world_target is None else np.array(T_world_target)
        self.T_world_opening = self.T_world_target @ np.asarray(obj.T_target_opening, dtype=float)
        self._T_opening_world = [  # the opening and its twins, for judging
            invert(self.T_world_target @ T) for T in obj.symmetry.openings(obj.T_target_opening)
        ]
        if T_world_tcp is None:
            T_world_tcp = self.T_world_opening.copy()
            T_world_tcp[:3, 3] += 0.02 * T_world_tcp[:3, 2]
        if pieces is None:
            from estac.models.collision import collision_geometry

            pieces = collision_geometry(obj)
        chosen_grasp = grasp or obj.grasp
        if chosen_grasp is None:
            raise ValueError(f"{obj.object_id}: no grasp (where the pads hold it) given")
        self.grasp = chosen_grasp
        self.servo_config = servo_config or ServoConfig()
        spec = build_scene(
            obj, pieces, self.grasp, self.T_world_target, np.asarray(T_world_tcp), scene_config
        )
        self.model = spec.compile()
        self.spec = spec  # the scene as built: ``spec.to_xml()`` is its MJCF (estac-assets scene)
        self.data = mujoco.MjData(self.model)
        log.debug(
            "world for %s: %d geoms, held part %.1f g", obj.object_id, self.model.ngeom,
            1e3 * float(self.model.body(HELD_BODY).mass[0]),
        )
        self._tool_mocap = int(self.model.body(TOOL_BODY).mocapid[0])
        self._held_body = self.model.body(HELD_BODY).id
        self._finger_body = self.model.body(FINGER_BODY).id
        self.T_tcp_pad = invert(obj.T_target_tip) @ self.grasp.T_held_pad
        self._T_pad_tcp = invert(self.T_tcp_pad)
        self._substeps = max(1, round(self.servo_config.control_period_s / self.model.opt.timestep))
        self._control_period_s = self._substeps * float(self.model.opt.timestep)
        # live views of MuJoCo's buffers, read or written every tick without a lookup
        self._bad_qacc_warning = self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        self._tool_pos = self.data.mocap_pos[self._tool_mocap]
        self._tool_quat = self.data.mocap_quat[self._tool_mocap]
        self._pad_pos = self.data.xpos[self._finger_body]
        self._pad_quat = self.data.xquat[self._finger_body]
        self._held_pos = self.data.xpos[self._held_body]
        self._held_xmat = self.data.xmat[self._held_body]
        self._tool_vel = np.zeros(6)
        self._tool_moving = False  # at rest on its target: no servo update needed
        self._target_pos = self.data.mocap_pos[self._tool_mocap].copy()
        self._target_quat = self.data.mocap_quat[self._tool_mocap].copy()
        # per control tick: time, then pad pos (3) + quat (4), held body pos (3) + xmat (9)
        self._history = np.full((HISTORY_LENGTH, 20), -np.inf)
        self._history_count = 0
        mujoco.mj_forward(self.model, self.data)
        self._record_head_offset()

    # --- time -------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return float(self.data.time)

    @property
    def control_period_s(self) -> float:
        return self._control_period_s

    def advance_to(self, t_s: float) -> None:
        """Step the physics (tool updates every control period) until ``time_s >= t_s``."""
        half_step = 0.5 * self.model.opt.timestep
        while self.data.time < t_s - half_step:
            self._control_tick()
        if not np.isfinite(self.data.qpos).all():
            raise self._diverged()

    def advance(self, dt_s: float) -> None:
        self.advance_to(self.time_s + dt_s)

    def _control_tick(self) -> None:
        if self._tool_moving:
            new_pos, new_quat, self._tool_vel = servo_step(
                self._tool_pos,
                self._tool_quat,
                self._tool_vel,
                self._target_pos,
                self._target_quat,
                self._control_period_s,
                self.servo_config,
            )
            if float(self._tool_vel @ self._tool_vel) < 1e-14:  # settled: snap and rest
                self._tool_vel[:] = 0.0
                self._tool_moving = False
                new_pos, new_quat = self._target_pos, self._target_quat
            self._tool_pos[:], self._tool_quat[:] = new_pos, new_quat
        mujoco.mj_step(self.model, self.data, nstep=self._substeps)
        if self._bad_qacc_warning.number:  # MuJoCo reset the state; NaN: see advance_to
            raise self._diverged()
        self._record_head_offset()

    def _diverged(self) -> RuntimeError:
        return RuntimeError(f"simulation of {self.obj.object_id} diverged at t={self.time_s}s")

    # --- the tool (what the arm measures and commands) -----------------------------------
    def tcp_matrix(self) -> NDArray:
        """T_world_tcp: the measured tool (TCP) pose, (4, 4)."""
        m = self._tool_mocap
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, self.data.mocap_quat[m])
        return transform(R.reshape(3, 3), self.data.mocap_pos[m])

    def set_tool_target(self, T_world_tcp: NDArray) -> None:
        """Where the tool should go (servoL target); it moves there as time advances."""
        T = np.asarray(T_world_tcp, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("the tool target must be a finite 4x4 transform")
        self._target_pos = T[:3, 3].copy()
        quat = quat_wxyz(T[:3, :3])
        # keep the quaternion in the tool's hemisphere so the update takes the short way
        if float(np.dot(quat, self.data.mocap_quat[self._tool_mocap])) < 0:
            quat = -quat
        self._target_quat = quat
        self._tool_moving = True

    def stop_tool(self) -> None:
        """Brake: the target becomes the current pose (the servo decelerates and holds)."""
        m = self._tool_mocap
        self._target_pos = self.data.mocap_pos[m].copy()
        self._target_quat = self.data.mocap_quat[m].copy()
        self._tool_moving = True  # still has to brake

    # --- what the gel camera sees -----------------------------------------------------------
    def _head_offset(self, state: NDArray) -> NDArray:
        """The head's pose in its rest pose on the pads (identity when nothing pushes), from a
        history row: pad (finger) pos, quat, held body pos, xmat. The finger's own deflection
        is not in it: the gel camera rides on the pads."""
        R_world_pad = np.empty(9)
        mujoco.mju_quat2Mat(R_world_pad, state[3:7])
        T_world_pad = transform(R_world_pad.reshape(3, 3), state[:3])
        T_world_held = transform(state[10:19].reshape(3, 3), state[7:10])
        return invert(T_world_pad) @ T_world_held

    def _state(self, out: NDArray | None = None) -> NDArray:
        """Pad pos, quat, held body pos, xmat: the 19 numbers ``_head_offset`` needs."""
        out = np.empty(19) if out is None else out
        out[:3], out[3:7] = self._pad_pos, self._pad_quat
        out[7:10], out[10:] = self._held_pos, self._held_xmat
        return out

    def _record_head_offset(self) -> None:
        row = self._history[self._history_count % HISTORY_LENGTH]
        row[0] = self.data.time
        self._state(row[1:])
        self._history_count += 1

    def head_offset_at(self, t_s: float) -> NDArray:
        """``T_pad_head`` at the latest recorded time <= ``t_s`` (the last ~8 s are kept).

        Searched back from the newest row: a sensor asks for a time a few ticks old."""
        latest_s = t_s + 1e-9
        count = self._history_count
        for age in range(min(count, HISTORY_LENGTH)):
            row = self._history[(count - 1 - age) % HISTORY_LENGTH]
            if row[0] <= latest_s:
                return self._head_offset(row[1:])
        raise ValueError(f"no head pose recorded at or before t={t_s}s (too old)")

    # --- ground truth, for judging only ----------------------------------------------------
    def ground_truth(self) -> GroundTruth:
        T_world_held = transform(
            self.data.xmat[self._held_body].reshape(3, 3), self.data.xpos[self._held_body]
        )
        T_world_tip = T_world_held @ self._T_pad_tcp
        T_opening_tip = min(  # in the nearest of the opening and its twins
            (T @ T_world_tip for T in self._T_opening_world),
            key=lambda T: float(np.hypot(*T[:2, 3])),
        )
        force_n, penetration_m = self._held_contacts()
        return GroundTruth(
            t_s=self.time_s,
            T_world_tip=T_world_tip,
            T_opening_tip=T_opening_tip,
            insertion_depth_m=float(-T_opening_tip[2, 3]),
            lateral_error_m=float(np.hypot(*T_opening_tip[:2, 3])),
            contact_force_n=force_n,
            max_penetration_m=penetration_m,
            T_pad_head=self._head_offset(self._state()),
        )

    def offset_admitted(self, depth_m: float, *, step_m: float, tolerance_m: float) -> bool:
        """Whether the tip's offset from the nearest hole's axis is play of the fit, not a place
        beside the hole: the held part, resting on the pads, slid straight from the axis to
        where the tool holds it now never cuts into the world more than ``tolerance_m`` beyond
        its overlap where it is (checked every ``step_m``). The slide runs at the tip's depth,
        raised to ``depth_m`` where it went deeper (the axis there may be the seat's floor).
        For judging only; the state is restored."""
        truth = self.ground_truth()
        T_world_opening = truth.T_world_tip @ invert(truth.T_opening_tip)
        R_world_opening = T_world_opening[:3, :3]
        offset_world = R_world_opening @ np.array([*truth.T_opening_tip[:2, 3], 0.0])
        T_end = self.tcp_matrix()
        T_end[:3, 3] += R_world_opening[:, 2] * max(0.0, truth.insertion_depth_m - depth_m)
        limit_m = self.penetration_at_m(T_end) + tolerance_m
        steps = max(1, math.ceil(float(np.linalg.norm(offset_world)) / step_m))
        for k in range(steps):
            T_along = T_end.copy()
            T_along[:3, 3] -= offset_world * (1.0 - k / steps)
            if self.penetration_at_m(T_along) > limit_m:
                return False
        return True

    def penetration_at_m(self, T_world_tcp: NDArray) -> float:
        """How deep the held part, resting on the pads with the tool at ``T_world_tcp``, would
        cut into the world (0 when free): for placing simulated starts. The state is restored."""
        m = self._tool_mocap
        saved = (self.data.mocap_pos[m].copy(), self.data.mocap_quat[m].copy(),
                 self.data.qpos.copy(), self.data.qvel.copy())
        try:
            self.data.mocap_pos[m] = T_world_tcp[:3, 3]
            self.data.mocap_quat[m] = quat_wxyz(T_world_tcp[:3, :3])
            self.data.qpos[:] = self.model.qpos0
            mujoco.mj_forward(self.model, self.data)
            return self._held_contacts()[1]
        finally:
            self.data.mocap_pos[m], self.data.mocap_quat[m] = saved[0], saved[1]
            self.data.qpos[:], self.data.qvel[:] = saved[2], saved[3]
            mujoco.mj_forward(self.model, self.data)

    def _held_contacts(self) -> tuple[float, float]:
        """Total normal force on the held part and its deepest penetration."""
        force = np.zeros(6)
        total_n, penetration_m = 0.0, 0.0
        geom_body = self.model.geom_bodyid
        for i in range(self.data.ncon):
            contact = self.data.contact[i]
            if self._held_body not in (geom_body[contact.geom1], geom_body[contact.geom2]):
                continue
            mujoco.mj_contactForce(self.model, self.data, i, force)
            total_n += float(force[0])
            penetration_m = max(penetration_m, float(-contact.dist))
        return total_n, penetration_m
