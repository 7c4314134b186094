"""The simulated GelSight Mini: the gel view of the held head, rendered from the physics.

The gel camera sits behind the sensing pad and looks along the pad normal at the head's flat
face. When the head moves on the compliant pads by ``T_pad_head`` (``estac.models.world``), the face
plane's image moves by the plane-induced homography of :func:`gel_homography`: in-plane slip
becomes a shift at 0.0634 mm/px (320 x 240), twist about the normal an in-plane rotation,
small tilts perspective terms. ``estac.tactile.synthetic.render_gel_frame`` then renders the gel
texture through it with LED drift, noise and MJPEG artefacts. Those are what the Mini's
driver delivers: it decodes the 3280x2464 stream at 1/8 scale, which leaves each pixel its
8x8 block's quantised mean and no block edges (``estac.tactile.synthetic.jpeg_dc_step``).

Timing: frames are captured every ``1 / frame_rate_hz`` (plus uniform jitter) of simulated
time and become readable ``latency_s`` later. ``read()`` advances the shared world to the next
readable frame (or returns the newest already readable one) and stamps it with its capture
time, so ``clock_s() - frame.t_s`` is the frame's true age.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from estac.core.device import DeviceNotConnectedError
from estac.models.catalogue import Grasp
from estac.tactile.sensor import SensorTimeout, TactileFrame, TactileSensor
from estac.tactile.synthetic import GEL_SHAPE, make_gel_texture, make_noise_field, render_gel_frame

GELSIGHT_MINI_MM_PER_PX = 0.0634  # at 320 x 240


@dataclass(frozen=True)
class SimGelSightConfig:
    frame_rate_hz: float = 15.0  # after the MJPEG decode (the paper's loop ran at 9-16 Hz)
    frame_jitter_s: float = 0.005  # uniform +- on each frame interval
    latency_s: float = 0.03  # capture to readable (exposure, USB, decode)
    mm_per_px: float = GELSIGHT_MINI_MM_PER_PX
    camera_distance_m: float = 0.02  # gel camera to the gel surface (sets the perspective)
    noise_sigma: float = 2.0  # grey levels
    jpeg_quality: int | None = 80  # MJPEG artefacts; None: lossless
    jpeg_reduced: bool = True  # as the 1/8 decode delivers them; False: 8x8 blocks of 320x240
    led_gain_drift: float = 0.03  # relative amplitude of the slow LED brightness drift
    led_bias_drift: float = 3.0  # grey levels
    led_drift_period_s: float = 40.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("frame_rate_hz", "mm_per_px", "camera_distance_m", "led_drift_period_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SimGelSightConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("latency_s", "noise_sigma", "led_gain_drift", "led_bias_drift"):
            if getattr(self, name) < 0:
                raise ValueError(
                    f"SimGelSightConfig.{name} must be >= 0, got {getattr(self, name)}"
                )
        if not 0 <= self.frame_jitter_s < 0.5 / self.frame_rate_hz:
            raise ValueError("SimGelSightConfig.frame_jitter_s must be in [0, half the period)")
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise ValueError(
                f"SimGelSightConfig.jpeg_quality must be 1..100, got {self.jpeg_quality}"
            )


def gel_homography(
    T_pad_head: NDArray,
    grip_width_m: float,
    *,
    mm_per_px: float = GELSIGHT_MINI_MM_PER_PX,
    camera_distance_m: float = 0.02,
    shape: tuple[int, int] = GEL_SHAPE,
) -> NDArray:
    """The homography (template px -> frame px) that the head's motion ``T_pad_head`` induces.

    Pad frame: origin midway between the pads, z the normal from the sensing gel into the head,
    so the sensed face is the plane z = -grip_width_m / 2. The camera is ``camera_distance_m``
    behind that face looking along +z, image u along pad x, v along pad y, the pad centre at the
    image centre; its focal length makes one pixel ``mm_per_px`` on the face. Identity when the
    head is at rest.
    """
    T = np.asarray(T_pad_head, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"T_pad_head must be (4, 4), got {T.shape}")
    rows, cols = shape
    cx, cy = (cols - 1) / 2, (rows - 1) / 2
    px_m = mm_per_px * 1e-3
    focal_px = camera_distance_m / px_m
    half_grip = 0.5 * grip_width_m
    R = T[:3, :3]
    # a face point (x, y) in head coordinates lies at R (x, y, -g/2) + t in the pad frame, and
    # at that plus (0, 0, g/2 + h) in the camera frame
    offset = T[:3, 3] - half_grip * R[:, 2] + np.array([0.0, 0.0, half_grip + camera_distance_m])
    K = np.array([[focal_px, 0.0, cx], [0.0, focal_px, cy], [0.0, 0.0, 1.0]])
    px_to_face = np.array([[px_m, 0.0, -cx * px_m], [0.0, px_m, -cy * px_m], [0.0, 0.0, 1.0]])
    H = K @ np.column_stack([R[:, 0], R[:, 1], offset]) @ px_to_face
    return H / H[2, 2]


@functools.lru_cache(maxsize=4)
def _gel_texture(seed: int) -> NDArray[np.float32]:
    """The gel texture of ``seed``, read-only: made once per process (it costs ~0.15 s, as
    much as the physics of a few simulated seconds), shared by every sensor of that seed."""
    texture = make_gel_texture(seed)
    texture.flags.writeable = False
    return texture


class GelPads(Protocol):
    """What the simulated sensor may reach of the world (a ``SimWorld``): the clock and where
    the held head sits on the pads. No ground truth of the target."""

    grasp: Grasp

    @property
    def time_s(self) -> float: ...

    def advance(self, dt_s: float) -> None: ...

    def advance_to(self, t_s: float) -> None: ...

    def head_offset_at(self, t_s: float) -> NDArray: ...


class SimGelSight(TactileSensor):
    """A ``TactileSensor`` whose frames show the held head on the pads of a simulated world."""

    def __init__(self, world: GelPads, config: SimGelSightConfig | None = None) -> None:
        self._pads = world
        self.config = config or SimGelSightConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self._texture = _gel_texture(self.config.seed)
        self._noise_field = make_noise_field(self._rng, self._texture.shape)
        self._connected = False
        self._next_capture_s = world.time_s
        self._drift_phase = self._rng.uniform(0.0, 2 * np.pi, 2)

    def connect(self) -> None:
        self._connected = True
        self._next_capture_s = self._pads.time_s + self._interval_s()

    @property
    def is_connected(self) -> bool:
        return self._connected

    def disconnect(self) -> None:
        self._connected = False

    def clock_s(self) -> float:
        return self._pads.time_s

    def read(self, timeout_s: float = 1.0) -> TactileFrame:
        if not self._connected:
            raise DeviceNotConnectedError("SimGelSight.read() before connect()")
        latency_s = self.config.latency_s
        wait_s = self._next_capture_s + latency_s - self._pads.time_s
        if wait_s > timeout_s:
            self._pads.advance(timeout_s)
            raise SensorTimeout(f"no tactile frame within {timeout_s} s")
        if wait_s > 0:
            self._pads.advance_to(self._next_capture_s + latency_s)
        capture_s = self._next_capture_s
        self._next_capture_s = capture_s + self._interval_s()
        while self._next_capture_s + latency_s <= self._pads.time_s:  # skip stale frames
            capture_s = self._next_capture_s
            self._next_capture_s = capture_s + self._interval_s()
        return TactileFrame(t_s=capture_s, image=self.render(capture_s))

    def _interval_s(self) -> float:
        jitter = self.config.frame_jitter_s
        return 1.0 / self.config.frame_rate_hz + float(self._rng.uniform(-jitter, jitter))

    def render(self, t_s: float) -> NDArray[np.uint8]:
        """The gel image at world time ``t_s`` (recorded, so at most ~8 s old), as ``read``
        returns it; for a twin whose clock someone else advances (``estac-twin``)."""
        c = self.config
        H = gel_homography(
            self._pads.head_offset_at(t_s),
            self._pads.grasp.grip_width_m,
            mm_per_px=c.mm_per_px,
            camera_distance_m=c.camera_distance_m,
            shape=self._texture.shape,
        )
        angle = 2 * np.pi * t_s / c.led_drift_period_s + self._drift_phase
        return render_gel_frame(
            self._texture,
            H,
            gain=1.0 + c.led_gain_drift * float(np.sin(angle[0])),
            bias=c.led_bias_drift * float(np.sin(angle[1])),
            noise_sigma=c.noise_sigma,
            jpeg_quality=c.jpeg_quality,
            jpeg_reduced=c.jpeg_reduced,
            rng=self._rng,
            fast=True,  # strain is read in whole pixels: the bilinear warp is ample and 20x faster
            noise_field=self._noise_field,
        )
