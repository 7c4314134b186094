"""GelSight Mini driver: video-file replay, raw-buffer reduced decode, grabber semantics."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
import pytest
from contracts import TactileSensorContract

from estac.core.device import DeviceNotConnectedError
from estac.tactile import gelsight
from estac.tactile.gelsight import (
    GelSightMini,
    GelSightMiniConfig,
    decode_frame,
    reduction_factor,
)
from estac.tactile.sensor import SensorTimeout
from estac.tactile.synthetic import make_gel_texture

FPS = 20.0


def gel_image(seed: int, size: tuple[int, int]) -> np.ndarray:
    """A BGR gel-like image of ``size`` (w, h)."""
    grey = cv2.resize(make_gel_texture(seed), size, interpolation=cv2.INTER_CUBIC)
    return cv2.cvtColor(np.clip(grey, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[np.ndarray]]:
    """A 1280x960 MJPG .avi of 6 distinct frames, and the frames written."""
    path = tmp_path_factory.mktemp("gelsight") / "mini.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (1280, 960))
    assert writer.isOpened()
    frames = [gel_image(seed, (1280, 960)) for seed in range(6)]
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path, frames


def full_decode_reference(image: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return cv2.resize(grey, (320, 240), interpolation=cv2.INTER_AREA)


def test_video_file_replays_raw_buffers_at_reduced_scale(video) -> None:
    path, written = video
    with GelSightMini(GelSightMiniConfig(device=str(path))) as sensor:
        assert sensor.raw_buffers
        assert sensor.reduction == 4  # 1280x960 / 4 = 320x240
        frames = [sensor.read() for _ in written]
        with pytest.raises(SensorTimeout, match="end"):
            sensor.read()
    for k, frame in enumerate(frames):
        assert frame.image.shape == (240, 320) and frame.image.dtype == np.uint8
        assert frame.t_s == pytest.approx(k / FPS)  # the file's frame times, in order
        # the right frame, in order: closest to its own original
        errors = [
            np.abs(frame.image.astype(float) - full_decode_reference(o)).mean() for o in written
        ]
        assert int(np.argmin(errors)) == k and errors[k] < 3.0
    assert not sensor.is_connected


def test_full_decode_path_when_reduced_decode_is_off(video) -> None:
    path, written = video
    with GelSightMini(GelSightMiniConfig(device=str(path), reduced_decode=False)) as sensor:
        assert sensor.reduction == 1
        image = sensor.read().image
    assert np.abs(image.astype(float) - full_decode_reference(written[0])).mean() < 3.0


def test_other_codecs_replay_through_the_full_decode(tmp_path: Path) -> None:
    path = tmp_path / "mini.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (640, 480))
    written = [gel_image(seed, (640, 480)) for seed in range(2)]
    for frame in written:
        writer.write(frame)
    writer.release()
    with GelSightMini(GelSightMiniConfig(device=str(path))) as sensor:
        assert not sensor.raw_buffers and sensor.reduction == 1
        for original in written:
            image = sensor.read().image
            assert np.abs(image.astype(float) - full_decode_reference(original)).mean() < 4.0


@pytest.mark.parametrize("factor", [2, 4, 8])
def test_reduced_decode_is_close_to_full_decode(factor: int) -> None:
    size = (320 * factor, 240 * factor)
    ok, jpeg = cv2.imencode(".jpg", gel_image(7, size), [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    assert reduction_factor(size, (320, 240)) == factor
    reduced = decode_frame(jpeg.reshape(1, -1), (320, 240), factor)
    full = decode_frame(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), (320, 240))
    assert reduced.shape == full.shape == (240, 320)
    difference = np.abs(reduced.astype(float) - full)
    assert difference.mean() < 1.5 and np.percentile(difference, 99) < 8


def test_reduction_factor_for_the_mini_stream() -> None:
    assert reduction_factor((3280, 2464), (320, 240)) == 8
    assert reduction_factor((1640, 1232), (320, 240)) == 4
    assert reduction_factor((320, 240), (320, 240)) == 1


@pytest.mark.parametrize(
    "device", ["/dev/video-estac-absent", "no-such-gelsight-by-id-name", "/tmp/absent/x.avi"]
)
def test_absent_device_is_one_connection_error(device: str) -> None:
    sensor = GelSightMini(GelSightMiniConfig(device=device))
    with pytest.raises(ConnectionError, match="GelSight Mini"):
        sensor.connect()
    assert not sensor.is_connected


def test_absent_index_is_a_connection_error() -> None:
    with pytest.raises(ConnectionError, match="cannot open"):
        GelSightMini(GelSightMiniConfig(device=63)).connect()


def test_read_before_connect() -> None:
    with pytest.raises(DeviceNotConnectedError):
        GelSightMini().read()


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"width_px": 0}, "width_px"),
        ({"fourcc": "MJ"}, "fourcc"),
        ({"fps": 0}, "fps"),
        ({"device": -1}, "device"),
    ],
)
def test_config_validation_names_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        GelSightMiniConfig(**kwargs)


class FakeCamera:
    """A V4L2 capture stand-in delivering raw JPEGs whose grey level counts the frames."""

    instances: ClassVar[list[FakeCamera]] = []

    def __init__(self, target, backend) -> None:
        self.count = 0
        self.released = False
        self.props: dict[int, float] = {}
        self.lock = threading.Lock()
        self._jpegs = [
            cv2.imencode(".jpg", np.full((480, 640), 10 * k, np.uint8))[1].reshape(1, -1)
            for k in range(25)
        ]
        FakeCamera.instances.append(self)

    def isOpened(self) -> bool:
        return True

    def set(self, prop: int, value: float) -> bool:
        self.props[prop] = value
        return True

    def get(self, prop: int) -> float:
        return {cv2.CAP_PROP_FRAME_WIDTH: 640.0, cv2.CAP_PROP_FRAME_HEIGHT: 480.0}.get(prop, 0.0)

    def read(self):
        time.sleep(0.004)
        with self.lock:
            self.count += 1
            return True, self._jpegs[self.count % 25]

    def release(self) -> None:
        self.released = True


def test_grabber_returns_only_the_newest_unseen_frame(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(gelsight.cv2, "VideoCapture", FakeCamera)
    sensor = GelSightMini(GelSightMiniConfig(device=0))
    with sensor:
        camera = FakeCamera.instances[-1]
        assert camera.props[cv2.CAP_PROP_CONVERT_RGB] == 0
        assert sensor.raw_buffers and sensor.reduction == 2
        time.sleep(0.1)  # ~25 frames arrive; only the newest may be returned
        first = sensor.read()
        with camera.lock:
            newest = camera.count % 25
        lag = (10 * newest - round(first.image.mean())) % 250  # grey levels count frames mod 25
        assert lag <= 10 * 2  # at most two frames behind the grabber
        second = sensor.read()
        assert second.t_s > first.t_s
        assert sensor.clock_s() - second.t_s < 0.5
    assert camera.released and not sensor.is_connected
    with pytest.raises(DeviceNotConnectedError):
        sensor.read()


def test_by_id_name_resolves_to_the_v4l2_device(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    device = tmp_path / "video7"
    device.touch()
    (tmp_path / "usb-GelSight_GelSight_Mini-video-index0").symlink_to(device)
    monkeypatch.setattr(gelsight, "V4L_BY_ID", tmp_path)
    opened: list[tuple[object, int]] = []

    class RecordingCamera(FakeCamera):
        def __init__(self, target, backend) -> None:
            super().__init__(target, backend)
            opened.append((target, backend))

    monkeypatch.setattr(gelsight.cv2, "VideoCapture", RecordingCamera)
    with GelSightMini(GelSightMiniConfig(device="usb-GelSight_GelSight_Mini-video-index0")):
        pass
    assert opened == [(str(device.resolve()), cv2.CAP_V4L2)]
    with pytest.raises(ConnectionError, match="usb-GelSight_GelSight_Mini-video-index0"):
        GelSightMini(GelSightMiniConfig(device="usb-Other-video-index0")).connect()


class BusyCamera(FakeCamera):
    def read(self):
        return False, None


def test_busy_device_is_one_connection_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(gelsight.cv2, "VideoCapture", BusyCamera)
    config = GelSightMiniConfig(device=0, first_frame_timeout_s=0.05)
    with pytest.raises(ConnectionError, match="no frames"):
        GelSightMini(config).connect()
    assert FakeCamera.instances[-1].released


class TestGelSightMiniVideoContract(TactileSensorContract):
    @pytest.fixture
    def sensor(self, video) -> GelSightMini:
        return GelSightMini(GelSightMiniConfig(device=str(video[0])))


class TestGelSightMiniCameraContract(TactileSensorContract):
    """The live path, with OpenCV's capture patched where the driver looks it up."""

    @pytest.fixture
    def sensor(self, monkeypatch: pytest.MonkeyPatch) -> GelSightMini:
        monkeypatch.setattr(gelsight.cv2, "VideoCapture", FakeCamera)
        return GelSightMini(GelSightMiniConfig(device=0))
