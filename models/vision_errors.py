"""A real system's error budget for the vision start: what the twin's sensors get wrong.

With exact sensors the twin's vision start was 0.04-0.17 mm and 0.04-0.2 deg off, where the
paper's robot saw 1-7 mm and 0.5-5 deg. The errors of a real cell, each drawn once per
simulated session (one trial) from ``VisionErrorBudget`` with its own random stream, so the
seeded scene, camera pose and sensor noise stay those of the ideal twin:

- **hand-eye**: the checkerboard calibration's ``T_tcp_cam`` is off the true mount: the twin
  runs that calibration (``estac.models.hand_eye_calibration``) with the corner noise, the
  arm's kinematic error at each station and the unit's lens error in its inputs;
- **robot kinematics**: the reported TCP at the capture pose is off the true one, which a
  single capture cannot tell from a hand-eye error, so it composes with it;
- **TCP offset**: the object's tip is not where the configured TCP offset puts it: the arm
  reports and moves the configured TCP, the tip sits at ``T_tcp_tip`` from it;
- **intrinsics**: the lens is not the factory calibration: the twin renders with the true
  focal lengths and principal point and the frame reports the nominal ``K``;
- **depth**: a per-unit scale bias, and flying pixels (depths between foreground and
  background) at edges, beside the stereo noise and holes of ``estac.models.sim_camera``;
- **the operator's click**: Gaussian pixel noise around the opening.

Values and sources: docs/simulation.md ("Vision error budget"). On by default for a vision
start in the twin; ``--ideal-sensors`` turns it off.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from estac.models.hand_eye_calibration import calibrate_hand_eye, small_transform


@dataclass(frozen=True)
class VisionErrorBudget:
    """Standard deviations, per axis; all 0 is the ideal twin (``ideal()``)."""

    corner_sigma_px: float = 0.2  # the hand-eye calibration's checkerboard corners
    kinematic_sigma_mm: float = 0.5
    kinematic_sigma_deg: float = 0.05
    tcp_offset_sigma_mm: float = 0.5
    focal_sigma: float = 0.005  # fraction of the focal length
    principal_point_sigma_px: float = 2.0
    depth_scale_sigma: float = 0.003  # fraction of the depth
    flying_pixel_prob: float = 0.3  # of the edge pixels that keep a depth
    click_sigma_px: float = 3.0

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"VisionErrorBudget.{item.name} must be finite and >= 0, "
                                 f"got {value}")
        if self.flying_pixel_prob > 1.0:
            raise ValueError("VisionErrorBudget.flying_pixel_prob must be in [0, 1]")

    @classmethod
    def ideal(cls) -> VisionErrorBudget:
        """Exact sensors: the twin as it was before the budget."""
        return cls(**{item.name: 0.0 for item in fields(cls)})

    @property
    def is_ideal(self) -> bool:
        return all(getattr(self, item.name) == 0.0 for item in fields(self))


@dataclass(frozen=True)
class VisionErrors:
    """One session's draw."""

    T_cam_believed: NDArray  # (4, 4) the camera's believed frame in its true one
    T_tcp_tip: NDArray  # (4, 4) the true tip in the configured TCP frame
    focal_scale: tuple[float, float]  # true fx, fy over the nominal
    principal_offset_px: tuple[float, float]  # true cx, cy minus the nominal
    depth_scale: float  # reported depth over the true
    click_sigma_px: float
    flying_pixel_prob: float

    def true_K(self, K_nominal: NDArray) -> NDArray:
        """The lens the twin renders with, for a camera calibrated as ``K_nominal``."""
        K = np.array(K_nominal, dtype=float)
        K[0, 0] *= self.focal_scale[0]
        K[1, 1] *= self.focal_scale[1]
        K[0, 2] += self.principal_offset_px[0]
        K[1, 2] += self.principal_offset_px[1]
        return K

    def believed_start(self, T_cam_opening_est: NDArray) -> NDArray:
        """Where the tip goes, in the true camera frame, when the arm is sent to the opening
        the estimate ``T_cam_opening_est`` shows: through the believed camera frame, then off
        by the TCP offset error."""
        return self.T_cam_believed @ np.asarray(T_cam_opening_est, dtype=float) @ self.T_tcp_tip


def draw_vision_errors(budget: VisionErrorBudget, rng: np.random.Generator,
                       K_nominal: NDArray) -> VisionErrors:
    """One session's errors for a camera calibrated as ``K_nominal``: the lens and the depth
    unit first, then the arm's, then the hand-eye calibration taken through that lens."""
    focal = 1.0 + rng.normal(0.0, budget.focal_sigma, 2)
    principal = rng.normal(0.0, budget.principal_point_sigma_px, 2)
    depth_scale = float(1.0 + rng.normal(0.0, budget.depth_scale_sigma))
    kinematic_sigma_m = budget.kinematic_sigma_mm * 1e-3
    kinematic_sigma_rad = math.radians(budget.kinematic_sigma_deg)
    kinematic = small_transform(rng, kinematic_sigma_m, kinematic_sigma_rad)
    tcp_offset = small_transform(rng, budget.tcp_offset_sigma_mm * 1e-3, 0.0)
    errors = VisionErrors(
        T_cam_believed=np.eye(4),
        T_tcp_tip=tcp_offset,
        focal_scale=(float(focal[0]), float(focal[1])),
        principal_offset_px=(float(principal[0]), float(principal[1])),
        depth_scale=depth_scale,
        click_sigma_px=budget.click_sigma_px,
        flying_pixel_prob=budget.flying_pixel_prob,
    )
    hand_eye = calibrate_hand_eye(errors.true_K(K_nominal), K_nominal, budget.corner_sigma_px,
                                  kinematic_sigma_m, kinematic_sigma_rad, rng)
    return dataclasses.replace(errors, T_cam_believed=kinematic @ hand_eye)


def session_errors(budget: VisionErrorBudget | None, seed: int,
                   K_nominal: NDArray) -> VisionErrors | None:
    """The draw for a session seed, from the budget's own stream (drawing it leaves the
    scene's draws as they were); None without a budget or with the ideal one."""
    if budget is None or budget.is_ideal:
        return None
    return draw_vision_errors(budget, np.random.default_rng([seed, 24]), K_nominal)


def click_rng(seed: int) -> np.random.Generator:
    """The operator's hand for a session seed: a stream of its own, as the draw's."""
    return np.random.default_rng([seed, 24, 1])
