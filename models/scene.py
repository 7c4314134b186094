"""The MuJoCo insertion scene: a table, a static target and a tool holding the object.

Bodies and frames (all 4x4 homogeneous transforms, metres):

- ``target``: a static body at ``T_world_target`` (the catalogue's assembled frame of the
  target placed in the world). Its convex collision pieces and its visual mesh keep their
  assembled-frame coordinates.
- ``tool``: a mocap body whose frame IS the TCP: the point where the object's tip would be
  with a rigid grasp, oriented like the opening frame when inserted (+z back along the
  object, out of the hole). ``estac.models.world`` moves it like UR servoL.
- ``held``: child of ``tool``, its frame the grasp frame: origin midway between the two pads,
  z the pad normal pointing from the sensing gel into the object, x/y in the pad plane (the
  tactile image's u/v axes).
  Three slide and three hinge joints along the pad axes, with springs and dampers, are the
  gel's 6-DoF compliance; their origin is the pad centre, so the object twists and tilts
  about the grasp. This is deliberately not a free body on a soft weld: there the rotational
  compliance is whatever the weld's solver softness happens to be, and a plug started 2 mm off
  tilts over the rim and slides in (docs/simulation.md). Here every stiffness is an explicit N/m or
  N m/rad in ``GraspCompliance``.
- Two visual pads (``pad_on``, ``pad_off``) on the tool: the gel surfaces on either side.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import mujoco
import numpy as np
import trimesh
from numpy.typing import NDArray

from estac.models.catalogue import Grasp, InsertionObject, SpringPin

TABLE_HALF_SIZE_M = (0.5, 0.5, 0.02)
OFFSCREEN_SIZE_PX = (1280, 960)  # big enough for 848x480 RGB-D frames
PLASTIC_DENSITY_KG_M3 = 1200.0
BRASS_DENSITY_KG_M3 = 8500.0
TARGET_RGBA = (0.7, 0.72, 0.75, 1.0)
HELD_RGBA = (0.85, 0.55, 0.2, 1.0)
PIECE_RGBA = (0.9, 0.4, 0.3, 0.5)  # collision pieces (group 3, hidden unless asked for)

# Names looked up by models.world once the model is compiled.
TOOL_BODY = "tool"
HELD_BODY = "held"
FINGER_BODY = "finger"  # the compliant finger that carries the pads
FINGER_JOINTS = ("finger_x", "finger_y", "finger_z")
TARGET_BODY = "target"
COMPLIANCE_JOINTS = ("slip_x", "slip_y", "press_z", "tilt_x", "tilt_y", "twist_z")


class ConvexPieces(Protocol):
    """Convex collision pieces of both parts, in the assembled frame (models.collision)."""

    held: Sequence[trimesh.Trimesh]
    target: Sequence[trimesh.Trimesh]


@dataclass(frozen=True)
class ContactConfig:
    """Contact and integrator settings that hold sub-millimetre clearances (docs/simulation.md)."""

    timestep_s: float = 0.001
    solref_timeconst_s: float = 0.002  # contact stiffness as a time constant
    solref_dampratio: float = 1.0
    solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)
    friction: float = 0.4  # sliding friction coefficient (plastic on plastic / metal)
    solver_iterations: int = 50

    def __post_init__(self) -> None:
        for name in ("timestep_s", "solref_timeconst_s", "solref_dampratio"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.solref_timeconst_s < 2 * self.timestep_s:
            raise ValueError("solref_timeconst_s must be >= 2 * timestep_s (MuJoCo's stable limit)")
        if len(self.solimp) != 5 or not 0 < self.solimp[0] <= self.solimp[1] < 1:
            raise ValueError(f"solimp must be (dmin, dmax, width, mid, power), got {self.solimp}")
        if self.friction < 0:
            raise ValueError(f"friction must be >= 0, got {self.friction}")
        if self.solver_iterations < 1:
            raise ValueError(f"solver_iterations must be >= 1, got {self.solver_iterations}")


@dataclass(frozen=True)
class GraspCompliance:
    """The gel grasp as springs at the pad centre, in the pad frame (z = pad normal).

    Tangential 5 N/mm, the shear stiffness G A / t of the gel under the head (E ~ 0.3 MPa so
    G ~ 0.1 MPa, a 10 x 15 mm contact, 3 mm thick): the 15 px strain abort (0.48 mm of slip at
    0.0634 mm/px, shifted corners counted twice) then means 2.4 N and the 3 px deadband 0.5 N.
    (At 3 N/mm the deadband held the ESC's push below 0.3 N, too little for any lock's pins.)
    Twist follows from it over a GelSight Mini patch (a x b = 14 x 18 mm): k_t (a^2 + b^2) / 12
    ~ 0.2 N m/rad. Tilt compresses the gel instead (E ~ 0.3 MPa, 3 mm thick, two pads, a head
    face a little smaller than the patch): 2 E I / t ~ 0.5 N m/rad. Such a grasp lets a part
    tilt a few degrees under a rim contact, which is what wiggling exploits (and why
    ``rotation_locked`` exists for checking the geometry alone).

    Armature (inertia added to each spring's axis) stands in for the gel's own mass and
    keeps the explicit springs stable at a 1 ms step (stiffness * timestep^2 / inertia << 1);
    it also sets the effective mass that MuJoCo's mass-scaled contacts see: with the bare
    part (a few grams, less at a lever arm) wiggling contacts spiked to 0.24 mm penetration,
    with these values they stay below ~0.05 mm. The springs then resonate at 10-70 Hz, far
    above the 1 Hz dither, and the damping keeps them at a damping ratio of ~0.1-0.7.
    """

    tangential_stiffness_n_m: float = 5000.0  # slip in the pad plane (x, y)
    normal_stiffness_n_m: float = 10000.0  # pressing into the gel (z)
    tilt_stiffness_nm_rad: float = 0.5  # rotation about the in-plane axes (x, y)
    twist_stiffness_nm_rad: float = 0.2  # rotation about the pad normal (z)
    translational_damping_n_s_m: float = 15.0
    rotational_damping_nm_s_rad: float = 2e-3
    translational_armature_kg: float = 0.05
    rotational_armature_kg_m2: float = 2e-5
    # The compliant gripper's fingers, in series with the gel and invisible to its camera
    # (the paper: "a compliant gripper"): a press of 1 mm against a face splits into gel
    # slip the camera sees and finger deflection it does not, in inverse ratio to stiffness.
    finger_stiffness_n_m: float = 1500.0
    finger_damping_n_s_m: float = 15.0

    @classmethod
    def rotation_locked(cls) -> GraspCompliance:
        """A grasp that barely rotates (10x stiffer, more armature to stay stable), for checking
        that a hole is real: on the soft gel a part started 2 mm off can tilt over the rim and
        slide in (docs/simulation.md)."""
        return cls(
            tilt_stiffness_nm_rad=5.0,
            twist_stiffness_nm_rad=5.0,
            rotational_damping_nm_s_rad=1e-2,
            rotational_armature_kg_m2=5e-5,
        )

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not value > 0:
                raise ValueError(f"GraspCompliance.{name} must be > 0, got {value}")

    def stiffness(self) -> NDArray:
        """Per joint of ``COMPLIANCE_JOINTS``: N/m for the slides, N m/rad for the hinges."""
        t, n = self.tangential_stiffness_n_m, self.normal_stiffness_n_m
        tilt, twist = self.tilt_stiffness_nm_rad, self.twist_stiffness_nm_rad
        return np.array([t, t, n, tilt, tilt, twist])


@dataclass(frozen=True)
class SceneConfig:
    contact: ContactConfig = field(default_factory=ContactConfig)
    compliance: GraspCompliance = field(default_factory=GraspCompliance)
    gravity_m_s2: float = 9.81


def quat_wxyz(R: NDArray) -> NDArray:
    """MuJoCo's quaternion order (w, x, y, z) of a rotation matrix."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R, dtype=float).ravel())
    return quat


def _set_contact(geom: mujoco.MjsGeom, config: ContactConfig) -> None:
    geom.friction = [config.friction, 0.005, 0.0001]
    geom.solref = [config.solref_timeconst_s, config.solref_dampratio]
    geom.solimp = list(config.solimp)
    geom.condim = 4  # sliding + torsional friction


def _add_mesh_geom(
    spec: mujoco.MjSpec,
    body: mujoco.MjsBody,
    name: str,
    mesh: trimesh.Trimesh,
    T_body_mesh: NDArray,
    rgba: Sequence[float],
    contact: ContactConfig | None,
) -> None:
    """A mesh geom on ``body``, vertices mapped by ``T_body_mesh``: a colliding convex piece
    with ``contact`` (MuJoCo collides it as its hull), or with None a visual-only mesh (the
    part as the eye and the cameras see it; no contact, no mass, need not be closed)."""
    spec_mesh = spec.add_mesh()
    spec_mesh.name = name
    spec_mesh.uservert = trimesh.transform_points(mesh.vertices, T_body_mesh).ravel().tolist()
    spec_mesh.userface = np.asarray(mesh.faces, dtype=int).ravel().tolist()
    geom = body.add_geom()
    geom.name = name
    geom.type = mujoco.mjtGeom.mjGEOM_MESH
    geom.meshname = name
    geom.rgba = list(rgba)
    if contact is None:
        spec_mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        geom.contype = 0
        geom.conaffinity = 0
    else:
        _set_contact(geom, contact)
        geom.group = 3  # collision group: hidden by default, the visual mesh is shown


def _set_held_inertia(body: mujoco.MjsBody, mesh: trimesh.Trimesh, T_body_mesh: NDArray) -> None:
    """Mass and inertia of the held part (plastic), from its mesh when closed, else its box."""
    solid = mesh.copy() if mesh.is_volume else mesh.bounding_box_oriented.to_mesh()
    solid.apply_transform(T_body_mesh)
    solid.density = PLASTIC_DENSITY_KG_M3
    inertia = solid.moment_inertia  # about the centre of mass, body axes
    body.explicitinertial = True
    body.mass = float(solid.mass)
    body.ipos = solid.center_mass.tolist()
    body.fullinertia = [
        inertia[0, 0],
        inertia[1, 1],
        inertia[2, 2],
        inertia[0, 1],
        inertia[0, 2],
        inertia[1, 2],
    ]


def _add_finger(body: mujoco.MjsBody, compliance: GraspCompliance) -> None:
    """Three spring slides (pad frame) between the tool and the pads."""
    for axis, name in zip(np.eye(3), FINGER_JOINTS, strict=True):
        joint = body.add_joint()
        joint.name = name
        joint.type = mujoco.mjtJoint.mjJNT_SLIDE
        joint.axis = axis.tolist()
        joint.stiffness = [compliance.finger_stiffness_n_m, 0.0, 0.0]
        joint.damping = [compliance.finger_damping_n_s_m, 0.0, 0.0]
        joint.armature = compliance.translational_armature_kg


def _add_compliance(body: mujoco.MjsBody, compliance: GraspCompliance) -> None:
    axes = np.eye(3)
    stiffness = compliance.stiffness()
    for i, name in enumerate(COMPLIANCE_JOINTS):
        joint = body.add_joint()
        joint.name = name
        rotational = i >= 3
        joint.type = mujoco.mjtJoint.mjJNT_HINGE if rotational else mujoco.mjtJoint.mjJNT_SLIDE
        joint.axis = axes[i % 3].tolist()
        joint.stiffness = [float(stiffness[i]), 0.0, 0.0]
        damping = (
            compliance.rotational_damping_nm_s_rad
            if rotational
            else compliance.translational_damping_n_s_m
        )
        joint.damping = [damping, 0.0, 0.0]
        joint.armature = (
            compliance.rotational_armature_kg_m2
            if rotational
            else compliance.translational_armature_kg
        )


def _add_spring_pins(
    target: mujoco.MjsBody, pins: Sequence[SpringPin], config: ContactConfig
) -> None:
    """Each lock pin: a capsule on a slide joint along its axis, spring-loaded to its stop."""
    for i, pin in enumerate(pins):
        axis = np.asarray(pin.axis, dtype=float)
        body = target.add_body()
        body.name = f"pin_{i}"
        body.pos = list(pin.tip_m)
        volume_m3 = np.pi * pin.radius_m**2 * pin.length_m
        body.explicitinertial = True
        body.mass = BRASS_DENSITY_KG_M3 * volume_m3
        body.ipos = (0.5 * pin.length_m * axis).tolist()
        inertia = body.mass * pin.length_m**2 / 12  # a rod; the axial term is tiny
        body.inertia = [inertia, inertia, inertia]
        joint = body.add_joint()
        joint.name = f"pin_{i}"
        joint.type = mujoco.mjtJoint.mjJNT_SLIDE
        joint.axis = axis.tolist()
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.range = [0.0, pin.travel_m]
        joint.stiffness = [pin.stiffness_n_per_m, 0.0, 0.0]
        joint.springref = -pin.preload_n / pin.stiffness_n_per_m  # preloaded onto the stop
        joint.damping = [0.5, 0.0, 0.0]  # N s/m: a lightly damped pin, no chatter
        joint.armature = 0.001
        geom = body.add_geom()
        geom.name = f"pin_{i}"
        geom.type = mujoco.mjtGeom.mjGEOM_CAPSULE
        geom.fromto = [
            *(pin.radius_m * axis).tolist(),
            *((pin.length_m - pin.radius_m) * axis).tolist(),
        ]
        geom.size = [pin.radius_m, 0.0, 0.0]
        _set_contact(geom, config)
        geom.rgba = [0.8, 0.7, 0.3, 1.0]


def _add_pads(tool: mujoco.MjsBody, T_tcp_pad: NDArray, grasp: Grasp) -> None:
    """The two gel pads as visual boxes either side of the head (the sensing one at z < 0)."""
    thickness_m = 0.004
    for name, side in (("pad_on", -1.0), ("pad_off", 1.0)):
        offset_pad = np.array([0.0, 0.0, side * (grasp.grip_width_m + thickness_m) / 2])
        geom = tool.add_geom()
        geom.name = name
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = [grasp.half_size_m[0], grasp.half_size_m[1], thickness_m / 2]
        geom.pos = (T_tcp_pad[:3, :3] @ offset_pad + T_tcp_pad[:3, 3]).tolist()
        geom.quat = quat_wxyz(T_tcp_pad[:3, :3]).tolist()
        geom.contype = 0
        geom.conaffinity = 0
        geom.rgba = [0.15, 0.15, 0.18, 0.6] if side < 0 else [0.3, 0.3, 0.33, 0.6]


def build_scene(
    obj: InsertionObject,
    pieces: ConvexPieces,
    grasp: Grasp,
    T_world_target: NDArray,
    T_world_tcp: NDArray,
    config: SceneConfig | None = None,
) -> mujoco.MjSpec:
    """The scene's MjSpec (compile it with ``spec.compile()``), tool at ``T_world_tcp``."""
    config = config or SceneConfig()
    for name, T in (("T_world_target", T_world_target), ("T_world_tcp", T_world_tcp)):
        if np.shape(T) != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"{name} must be a finite 4x4 transform")
    if not pieces.held or not pieces.target:
        raise ValueError(f"{obj.object_id}: collision geometry needs pieces for both parts")
    contact = config.contact
    spec = mujoco.MjSpec()
    spec.modelname = f"insertion_{obj.object_id}"
    spec.option.timestep = contact.timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.iterations = contact.solver_iterations
    # one moving tree (tool, finger, held part; a lock's pins join it only through contact):
    # island discovery found nothing to split and cost ~5% of a step (same trajectories)
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_ISLAND
    spec.option.gravity = [0.0, 0.0, -config.gravity_m_s2]
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.visual.global_.offwidth, spec.visual.global_.offheight = OFFSCREEN_SIZE_PX
    spec.stat.extent = 1.0  # fixed clip planes: near 2 cm, far 5 m, whatever the object size
    spec.visual.map.znear = 0.02
    spec.visual.map.zfar = 5.0

    light = spec.worldbody.add_light()
    light.pos = [0.3, -0.3, 1.5]
    light.dir = [-0.2, 0.2, -1.0]
    light.castshadow = False  # shadows cost 10x on the software renderer
    table = spec.worldbody.add_geom()
    table.name = "table"
    table.type = mujoco.mjtGeom.mjGEOM_BOX
    table.size = list(TABLE_HALF_SIZE_M)
    table.pos = [0.0, 0.0, -TABLE_HALF_SIZE_M[2]]
    table.rgba = [0.55, 0.45, 0.35, 1.0]
    _set_contact(table, contact)

    target = spec.worldbody.add_body()
    target.name = TARGET_BODY
    target.pos = T_world_target[:3, 3].tolist()
    target.quat = quat_wxyz(T_world_target[:3, :3]).tolist()
    _add_mesh_geom(spec, target, "target_visual", obj.target_mesh, np.eye(4), TARGET_RGBA, None)
    for i, piece in enumerate(pieces.target):
        _add_mesh_geom(spec, target, f"target_{i}", piece, np.eye(4), PIECE_RGBA, contact)
    _add_spring_pins(target, obj.spring_pins, contact)
    for i in range(len(obj.spring_pins)):
        # a pin rides its slide joint inside the lock: contacts with its own chamber, or with
        # the table the lock stands on, only cost narrow phase (MuJoCo filters parent-child
        # pairs only when the parent moves)
        for other in (TARGET_BODY, "world"):
            exclude = spec.add_exclude()
            exclude.bodyname1, exclude.bodyname2 = other, f"pin_{i}"

    tool = spec.worldbody.add_body()
    tool.name = TOOL_BODY
    tool.mocap = True
    tool.pos = T_world_tcp[:3, 3].tolist()
    tool.quat = quat_wxyz(T_world_tcp[:3, :3]).tolist()
    T_tcp_pad = np.linalg.inv(obj.T_target_tip) @ grasp.T_held_pad
    finger = tool.add_body()
    finger.name = FINGER_BODY
    finger.pos = T_tcp_pad[:3, 3].tolist()
    finger.quat = quat_wxyz(T_tcp_pad[:3, :3]).tolist()
    finger.mass = 0.01  # massless in effect: the armature carries the dynamics
    finger.inertia = [1e-7, 1e-7, 1e-7]
    # As MuJoCo compiled it when no inertial frame was given (the body's own pose), stated so
    # that the MJCF export (estac-assets scene) writes the same inertial.
    finger.explicitinertial = True
    finger.ipos = finger.pos
    finger.iquat = finger.quat
    _add_finger(finger, config.compliance)
    _add_pads(finger, np.eye(4), grasp)

    held = finger.add_body()
    held.name = HELD_BODY
    T_pad_held = np.linalg.inv(grasp.T_held_pad)
    _set_held_inertia(held, obj.held_mesh, T_pad_held)
    _add_compliance(held, config.compliance)
    _add_mesh_geom(spec, held, "held_visual", obj.held_mesh, T_pad_held, HELD_RGBA, None)
    for i, piece in enumerate(pieces.held):
        _add_mesh_geom(spec, held, f"held_{i}", piece, T_pad_held, PIECE_RGBA, contact)
    return spec
