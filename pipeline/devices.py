"""The devices of a trial: the only part of the pipeline that differs between sim and robot.

``Devices`` holds an arm, a tactile sensor, an RGB-D camera and the hand-eye transform; the
hardware set has no ground truth. ``SimDevices`` adds ground truth from the MuJoCo world,
for judging only: the controllers never see it.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import trimesh
from numpy.typing import NDArray

from estac.control.arm import Arm
from estac.control.ur10 import UR10Arm, UR10Config
from estac.core.camera import RgbdCamera, RgbdFrame
from estac.core.frames import invert, ur_pose_to_matrix
from estac.core.registry import Registry
from estac.models.catalogue import InsertionObject
from estac.models.vision_errors import (
    VisionErrorBudget,
    VisionErrors,
    click_rng,
    session_errors,
)
from estac.tactile.sensor import TactileSensor

if TYPE_CHECKING:  # the twin's modules import MuJoCo, which the hardware path does without
    from estac.models.twin_parameters import TwinParameters

log = logging.getLogger(__name__)

HOME_ABOVE_M = 0.10  # the simulated tool waits this far above the opening ...
HOME_ASIDE_M = 0.12  # ... and this far to the side, out of the camera's view
TARGET_XY_RANGE_M = 0.03  # the simulated target stands within this of the table centre


@dataclass
class Devices:
    """Connected together, disconnected in reverse order (the arm stops first)."""

    arm: Arm
    tactile: TactileSensor
    camera: RgbdCamera
    T_tcp_cam: NDArray  # hand-eye calibration: the camera in the TCP frame
    prompt_px: tuple[float, float] | None = None  # the operator's click on the target
    _connected: list[object] = field(default_factory=list, repr=False)

    def operator_click(self, frame: RgbdFrame) -> tuple[float, float] | None:
        """Where the operator points at the target (None: the segmenter picks the centre)."""
        return self.prompt_px

    # Ground truth: none on hardware.
    def ground_truth_T_cam_target(self, tcp_pose_at_capture: NDArray) -> NDArray | None:
        return None

    def ground_truth_T_base_opening(self) -> NDArray | None:
        return None

    def ground_truth_start_error(self, T_base_opening_est: NDArray, obj: InsertionObject
                                 ) -> tuple[float, float] | None:
        """(te m, re deg) of where the tip goes when sent to the estimated opening."""
        return None

    def true_insertion_m(self) -> tuple[float, float] | None:
        """(depth below the mouth, distance from the hole's axis) of the held tip."""
        return None

    def true_offset_admitted(self, depth_m: float, step_m: float, tolerance_m: float
                             ) -> bool | None:
        """Whether the tip's offset from the axis is the fit's play (``SimWorld``'s)."""
        return None

    def ground_truth_penetration_m(self, tcp_pose: NDArray) -> float | None:
        return None

    def __enter__(self) -> Devices:
        try:
            for device in (self.arm, self.tactile, self.camera):
                device.connect()
                self._connected.append(device)
        except BaseException:
            self._disconnect()
            raise
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._disconnect()

    def _disconnect(self) -> None:
        while self._connected:
            device = self._connected.pop()
            try:
                device.disconnect()  # type: ignore[attr-defined]
            except Exception:  # keep releasing the others
                log.exception("could not disconnect %s", type(device).__name__)


@dataclass
class SimDevices(Devices):
    """The MuJoCo twins; ``world`` answers the ground-truth questions."""

    world: object = None  # models.world.SimWorld (typed loosely: mujoco loads lazily)
    errors: VisionErrors | None = None  # the session's vision error draw (None: ideal)
    click_rng: np.random.Generator | None = None  # the operator's hand

    def operator_click(self, frame: RgbdFrame) -> tuple[float, float] | None:
        """The simulated operator clicks the opening's centre, as SAM2 was prompted in the
        paper, in the true image, with the budget's pixel noise."""
        T_cam_opening = invert(self.camera.T_world_cam) @ self.world.T_world_opening
        u, v, w = self.camera.K @ T_cam_opening[:3, 3]  # the lens, not the calibration
        click = np.array([u / w, v / w])
        if self.errors is not None and self.click_rng is not None:
            click += self.click_rng.normal(0.0, self.errors.click_sigma_px, 2)
        return float(click[0]), float(click[1])

    def ground_truth_T_cam_target(self, tcp_pose_at_capture: NDArray) -> NDArray | None:
        """The target in the camera's true frame (the wrist camera sits where it was placed)."""
        return invert(self.camera.T_world_cam) @ self.world.T_world_target

    def ground_truth_start_error(self, T_base_opening_est: NDArray, obj: InsertionObject
                                 ) -> tuple[float, float] | None:
        """Where the tip goes (the TCP offset error included) against the true opening,
        symmetry-aware."""
        from estac.perception.metrics import pose_error

        T_tcp_tip = np.eye(4) if self.errors is None else self.errors.T_tcp_tip
        T_opening = np.asarray(obj.T_target_opening, dtype=float)
        T_target_est = np.asarray(T_base_opening_est) @ T_tcp_tip @ invert(T_opening)
        error = pose_error(T_target_est, self.world.T_world_target, T_opening, obj.symmetry)
        return error.te_m, error.re_deg

    def ground_truth_T_base_opening(self) -> NDArray | None:
        return self.world.T_world_opening.copy()

    def true_insertion_m(self) -> tuple[float, float] | None:
        truth = self.world.ground_truth()
        return truth.insertion_depth_m, truth.lateral_error_m

    def true_offset_admitted(self, depth_m: float, step_m: float, tolerance_m: float
                             ) -> bool | None:
        return self.world.offset_admitted(depth_m, step_m=step_m, tolerance_m=tolerance_m)

    def ground_truth_penetration_m(self, tcp_pose: NDArray) -> float | None:
        """How deep the held part would cut into the target with the TCP at ``tcp_pose``."""
        return self.world.penetration_at_m(ur_pose_to_matrix(tcp_pose))


def _random_target_pose(rng: np.random.Generator) -> NDArray:
    """Upright on the table, anywhere near the centre, any heading."""
    yaw = rng.uniform(-np.pi, np.pi)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0, 0, 1]]
    T[:2, 3] = rng.uniform(-TARGET_XY_RANGE_M, TARGET_XY_RANGE_M, 2)
    return T


def build_sim_devices(
    obj: InsertionObject, seed: int, sensors: VisionErrorBudget | None = None,
    twin: TwinParameters | None = None,
) -> SimDevices:
    """A seeded MuJoCo world with the target at a random pose, the tool waiting aside, and a
    wrist camera placed by the paper's protocol (``estac.perception.protocol``). ``sensors``:
    the vision error budget drawn for this session (None: ideal sensors); ``twin``: physical
    parameters changed from the twin's defaults (a sensitivity run)."""
    from estac.models.sim_arm import SimArm, TcpOffsetArm
    from estac.models.sim_camera import D435_K_848x480, session_camera
    from estac.models.sim_gelsight import SimGelSight
    from estac.models.twin_parameters import TwinParameters
    from estac.models.world import SimWorld
    from estac.perception.protocol import sample_camera_poses

    rng = np.random.default_rng(seed)
    T_world_target = _random_target_pose(rng)
    T_world_opening = T_world_target @ np.asarray(obj.T_target_opening, dtype=float)
    T_world_home = T_world_opening.copy()
    T_world_home[:3, 3] += (
        HOME_ABOVE_M * T_world_opening[:3, 2] + HOME_ASIDE_M * T_world_opening[:3, 0]
    )
    twin = twin or TwinParameters()
    world = SimWorld(twin.object(obj), T_world_target=T_world_target, T_world_tcp=T_world_home,
                     scene_config=twin.scene_config())
    errors = session_errors(sensors, seed, D435_K_848x480)
    camera = session_camera(world.model, world.data, seed, errors)
    corners_world = trimesh.transform_points(
        trimesh.bounds.corners(obj.target_mesh.bounds), T_world_target
    )
    size_px = (camera.config.width_px, camera.config.height_px)
    (T_world_cam,) = sample_camera_poses(T_world_opening, corners_world, camera.K_reported,
                                         size_px, 1, rng)
    camera.T_world_cam = T_world_cam
    # the wrist camera seen from the home pose, as the arm reports it
    T_tcp_cam = invert(T_world_home) @ T_world_cam
    arm: Arm = SimArm(world)
    if errors is not None:  # calibrated against the configured TCP, then off by the budget
        T_tcp_cam = errors.T_tcp_tip @ T_tcp_cam @ errors.T_cam_believed
        arm = TcpOffsetArm(arm, errors.T_tcp_tip)
    return SimDevices(
        arm=arm,
        tactile=SimGelSight(world, twin.gelsight_config(seed)),
        camera=camera,
        T_tcp_cam=T_tcp_cam,
        world=world,
        errors=errors,
        click_rng=None if errors is None else click_rng(seed),
    )


def load_hand_eye(path: str | Path) -> NDArray:
    """``T_tcp_cam`` from a JSON file ``{"T_tcp_cam": [[...4 rows...]]}`` (metres)."""
    path = Path(path)
    try:
        T = np.asarray(json.loads(path.read_text())["T_tcp_cam"], dtype=float)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(
            f"{path}: not a hand-eye file (JSON with a 4x4 'T_tcp_cam' in metres): {exc}"
        ) from exc
    R = T[:3, :3] if T.shape == (4, 4) else None
    if R is None or not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.any(T[3] != [0, 0, 0, 1]):
        raise ValueError(f"{path}: 'T_tcp_cam' must be a 4x4 rigid transform")
    if np.linalg.norm(T[:3, 3]) > 1.0:
        raise ValueError(f"{path}: 'T_tcp_cam' moves over 1 m: millimetres instead of metres?")
    return T


def build_hardware_devices(
    ur10_config: UR10Config,
    gelsight_device: int | str,
    hand_eye_path: str | Path,
    prompt_px: tuple[float, float] | None = None,
    camera_recording: Path | None = None,
) -> Devices:
    """UR10 over ur-rtde, a GelSight Mini, a RealSense (or its recording, played back by
    librealsense); nothing connects until ``with``."""
    from estac.perception.cameras import RealSenseCamera, RealSenseConfig
    from estac.tactile.gelsight import GelSightMini, GelSightMiniConfig

    return Devices(
        arm=UR10Arm(ur10_config),
        tactile=GelSightMini(GelSightMiniConfig(device=gelsight_device)),
        camera=RealSenseCamera(RealSenseConfig(playback_file=camera_recording)),
        T_tcp_cam=load_hand_eye(hand_eye_path),
        prompt_px=prompt_px,
    )


def add_device_arguments(parser: argparse.ArgumentParser) -> None:
    """The device-set flags ``build_devices`` reads (the MuJoCo twin unless told otherwise)."""
    group = parser.add_argument_group("hardware (default: the MuJoCo twin)")
    group.add_argument("--robot", default="sim", metavar="NAME",
                       help=f"device set: {', '.join(DEVICE_KINDS)} (default: sim, the twin; ur10: "
                       "UR10, GelSight Mini, RealSense)")
    group.add_argument("--robot-host", help="UR controller address (hostname or IP)")
    group.add_argument(
        "--tcp-offset", type=float, nargs=6, metavar=("X", "Y", "Z", "RX", "RY", "RZ"),
        default=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        help="flange -> object tip, metres and rotation vector (default: the flange)",
    )
    group.add_argument("--gelsight",
                       help="GelSight Mini: index, /dev/videoN, by-id name or stream URL")
    group.add_argument("--camera", choices=("sim", "realsense"), default="sim")
    group.add_argument("--camera-recording", type=Path, metavar="FILE",
                       help="--camera realsense from a recording (.bag/.db3) instead of a device")
    group.add_argument("--hand-eye", type=Path, help="JSON with the 4x4 T_tcp_cam (metres)")
    group.add_argument("--prompt", type=float, nargs=2, metavar=("U", "V"),
                       help="pixel on the target in the camera image (hardware)")
    add_sensor_arguments(group, "the twin's vision start")
    add_twin_argument(group)


def add_sensor_arguments(parser: argparse._ActionsContainer, what: str) -> None:
    """``--ideal-sensors``, or ``--sensor-errors`` (the default), into ``args.sensor_errors``:
    ``what`` with a real cell's vision error budget or with exact sensors."""
    sensors = parser.add_mutually_exclusive_group()
    sensors.add_argument("--sensor-errors", dest="sensor_errors", action="store_true",
                         default=True,
                         help=f"{what} with a real cell's errors (hand-eye calibration, TCP "
                         "offset, intrinsics, depth model, click; docs/simulation.md): the "
                         "default")
    sensors.add_argument("--ideal-sensors", dest="sensor_errors", action="store_false",
                         help=f"{what} with exact sensors instead")


def add_twin_argument(parser: argparse._ActionsContainer) -> None:
    """``--twin NAME=VALUE`` (repeatable): ``estac.models.twin_parameters``."""
    parser.add_argument("--twin", action="append", default=[], metavar="NAME=VALUE",
                        help="a physical parameter of the twin changed for this run, e.g. "
                        "grasp.finger_stiffness_n_m=5000 (repeatable; names in "
                        "docs/simulation.md)")


def ur10_config_from_args(args: argparse.Namespace) -> UR10Config:
    """``UR10Config`` from ``--robot-host`` and ``--tcp-offset``; ValueError names what lacks."""
    if not args.robot_host:
        raise ValueError("--robot-host is required to drive the UR10")
    return UR10Config(host=args.robot_host, tcp_offset=tuple(args.tcp_offset))


DeviceKind = Callable[[argparse.Namespace, InsertionObject, int, str], Devices]
DEVICE_KINDS: Registry[DeviceKind] = Registry("device set")


@DEVICE_KINDS.register("sim")
def _sim_devices(
    args: argparse.Namespace, obj: InsertionObject, seed: int, init_mode: str
) -> Devices:
    if args.camera != "sim" or args.gelsight or args.camera_recording:
        raise ValueError("--camera realsense, --camera-recording and --gelsight need --robot ur10")
    from estac.models.twin_parameters import TwinParameters

    return build_sim_devices(obj, seed, twin_sensors(init_mode, args.sensor_errors),
                             TwinParameters.parse(args.twin))


def twin_sensors(init_mode: str, sensor_errors: bool) -> VisionErrorBudget | None:
    """The vision error budget of a simulated trial: a real cell's for a vision start
    (``--ideal-sensors`` turns it off); none for starts placed from ground truth (the
    paper's perturbations are relative to a taught, truly aligned pose)."""
    return VisionErrorBudget() if init_mode == "vision" and sensor_errors else None


@DEVICE_KINDS.register("ur10")
def _ur10_devices(
    args: argparse.Namespace, obj: InsertionObject, seed: int, init_mode: str
) -> Devices:
    if init_mode != "vision":
        raise ValueError(f"--init {init_mode} needs ground truth: simulation only")
    if args.twin:
        raise ValueError("--twin changes the MuJoCo twin: not with --robot ur10")
    ur10_config = ur10_config_from_args(args)
    needed = (("--gelsight", args.gelsight), ("--hand-eye", args.hand_eye))
    missing = [flag for flag, value in needed if not value]
    if args.camera != "realsense":
        missing.append("--camera realsense")
    if missing:
        raise ValueError(f"--robot ur10 also needs {', '.join(missing)}")
    if args.camera_recording is not None and not args.camera_recording.is_file():
        raise ValueError(f"--camera-recording {args.camera_recording}: no such file")
    gelsight = int(args.gelsight) if args.gelsight.isdigit() else args.gelsight
    prompt = tuple(args.prompt) if args.prompt else None
    return build_hardware_devices(ur10_config, gelsight, args.hand_eye, prompt,
                                  args.camera_recording)


def build_devices(
    args: argparse.Namespace, obj: InsertionObject, seed: int, init_mode: str
) -> Devices:
    """The device set ``--robot`` names, from the flags of ``add_device_arguments``; starts
    other than ``vision`` (``init_mode``) need ground truth, so only the twin takes them."""
    return DEVICE_KINDS[args.robot](args, obj, seed, init_mode)
