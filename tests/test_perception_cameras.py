"""RGB-D cameras: one contract over the simulated D435, the RealSense driver (SDK faked) and
BOP replay; the simulated camera's geometry and noise; the BOP round trip."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import trimesh
from perception_scenes import RgbdCameraContract, fake_pyrealsense2, looking_down

from estac.core.recording import Recorder
from estac.models.catalogue import InsertionObject
from estac.models.sim_camera import SimCameraConfig, SimRgbdCamera
from estac.models.viewing_scene import build_viewing_scene
from estac.perception.cameras import (
    RealSenseCamera,
    RealSenseConfig,
    ReplayCamera,
    ReplayFinished,
    write_bop_folder,
)
from estac.perception.optional import MissingDependencyError
from estac.pipeline.recorded_devices import RecordedCamera

BOX_SIZE_M = (0.04, 0.02, 0.01)
BOX_OFFSET_M = (0.01, 0.0, 0.005)  # the box spans x -0.01..0.03, y -0.01..0.01, z 0..0.01


@pytest.fixture(scope="module")
def box_scene():
    box = trimesh.creation.box(BOX_SIZE_M)
    box.apply_translation(BOX_OFFSET_M)
    obj = InsertionObject("box", "box", box, box, np.eye(4), 0.01, "parametric")
    return build_viewing_scene(obj, np.eye(4))


def sim_camera(box_scene, height_m: float = 0.3, **config) -> SimRgbdCamera:
    model, data = box_scene
    return SimRgbdCamera(model, data, looking_down(height_m), config=SimCameraConfig(**config))


class TestSimCameraContract(RgbdCameraContract):
    @pytest.fixture
    def camera(self, box_scene):
        return sim_camera(box_scene)


class TestRealSenseContract(RgbdCameraContract):
    @pytest.fixture
    def camera(self, monkeypatch):
        monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2())
        return RealSenseCamera(RealSenseConfig(warmup_frames=3))


class TestReplayContract(RgbdCameraContract):
    @pytest.fixture
    def camera(self, box_scene, tmp_path):
        with sim_camera(box_scene) as source:
            frames = [source.read() for _ in range(3)]
        return ReplayCamera(write_bop_folder(tmp_path / "scene", frames))


def record(box_scene, path, count: int) -> list:
    """``count`` frames of the simulated camera, recorded as the pipeline records them."""
    with Recorder(path, {"test": True}) as recorder:
        with RecordedCamera(sim_camera(box_scene), recorder) as camera:
            return [camera.read() for _ in range(count)]


class TestRecordingReplayContract(RgbdCameraContract):
    @pytest.fixture
    def camera(self, box_scene, tmp_path):
        record(box_scene, tmp_path / "run.mcap", 3)
        return ReplayCamera(tmp_path / "run.mcap")


def test_a_recording_replays_its_frames(box_scene, tmp_path):
    frames = record(box_scene, tmp_path / "run.mcap", 2)
    with ReplayCamera(tmp_path / "run.mcap") as replay:
        for frame in frames:
            back = replay.read()
            np.testing.assert_allclose(back.depth_m, np.round(frame.depth_m * 1000) / 1000,
                                       atol=1e-6)  # recorded in millimetres
            assert np.mean(np.abs(back.rgb.astype(int) - frame.rgb)) < 3  # JPEG
            np.testing.assert_allclose(back.K, frame.K)
            assert back.t_s == pytest.approx(frame.t_s)
        assert replay.ground_truth(replay.last_frame_id) == {}


def test_realsense_reads_intrinsics_and_depth_scale_from_the_device(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2())
    with RealSenseCamera(RealSenseConfig(warmup_frames=0)) as camera:
        frame = camera.read()
    assert frame.K[0, 0] == 610.0 and frame.K[1, 1] == 611.0 and frame.K[0, 2] == 421.5
    assert frame.depth_m[100, 100] == pytest.approx(0.4) and frame.depth_m[0, 0] == 0.0


def test_realsense_without_package_or_device_says_so(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import raises ImportError
    with pytest.raises(MissingDependencyError, match=r"pyrealsense2.*estac\[realsense\]"):
        RealSenseCamera().connect()
    assert issubclass(MissingDependencyError, RuntimeError)  # one line from the CLI
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2(device=False))
    with pytest.raises(ConnectionError, match="No device connected"):
        RealSenseCamera().connect()


def test_sim_camera_projects_with_its_intrinsics(box_scene):
    """The box's top face (z = 0.01, 0.29 m from the camera) covers exactly the pixels that
    K projects its corners to (OpenCV pixel centres)."""
    with sim_camera(box_scene) as camera:
        _, depth = camera.render_ideal()
    K = camera.K
    rows, cols = np.nonzero(np.abs(depth - 0.29) < 1e-4)
    u_min, v_max = (K @ [-0.01, 0.01, 0.29])[:2] / 0.29  # camera y = -world y
    u_max, v_min = (K @ [0.03, -0.01, 0.29])[:2] / 0.29
    assert cols.min() == int(np.ceil(u_min)) and cols.max() == int(np.floor(u_max))
    assert rows.min() == int(np.ceil(v_min)) and rows.max() == int(np.floor(v_max))
    assert depth[0, 0] == pytest.approx(0.3, abs=1e-5)  # the table


def test_sim_depth_noise_grows_with_distance_squared(box_scene):
    spreads = {}
    for height_m in (0.3, 0.6):
        with sim_camera(box_scene, height_m, edge_hole_prob=0.0, depth_quantum_m=0.0) as camera:
            _, ideal = camera.render_ideal()
            noisy = camera.read().depth_m
        table = np.abs(ideal - height_m) < 1e-5
        spreads[height_m] = float(np.std(noisy[table] - ideal[table]))
        sigma = camera.config.depth_noise_coeff_per_m * height_m**2
        assert spreads[height_m] == pytest.approx(sigma, rel=0.05)
    assert spreads[0.6] / spreads[0.3] == pytest.approx(4.0, rel=0.1)


def test_sim_depth_is_quantised_to_millimetres(box_scene):
    with sim_camera(box_scene) as camera:
        depth_m = camera.read().depth_m
    steps = depth_m[depth_m > 0].astype(np.float64) / camera.config.depth_quantum_m
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-4)
    assert len(np.unique(depth_m)) > 3  # noise moves readings across steps


def test_sim_depth_has_holes_at_edges_only_and_is_seeded(box_scene):
    with sim_camera(box_scene, seed=3) as camera:
        _, ideal = camera.render_ideal()
        first = camera.read().depth_m
    with sim_camera(box_scene, seed=3) as camera:
        again = camera.read().depth_m
    np.testing.assert_array_equal(first, again)
    edges = np.zeros(ideal.shape, dtype=bool)
    edges[:, 1:] |= np.abs(np.diff(ideal, axis=1)) > 0.005
    edges[1:, :] |= np.abs(np.diff(ideal, axis=0)) > 0.005
    assert np.count_nonzero(first[edges] == 0) > 0.2 * edges.sum()
    assert np.count_nonzero(first[~edges] == 0) < 0.01 * (~edges).sum()


def test_sim_camera_rejects_bad_config_and_pose(box_scene):
    with pytest.raises(ValueError, match="edge_hole_prob"):
        SimCameraConfig(edge_hole_prob=1.5)
    camera = sim_camera(box_scene)
    with pytest.raises(ValueError, match="rigid"):
        camera.T_world_cam = np.diag([2.0, 1.0, 1.0, 1.0])


def test_bop_round_trip_is_exact(box_scene, tmp_path):
    with sim_camera(box_scene) as camera:
        frames = [camera.read() for _ in range(2)]
    poses = [np.linalg.inv(looking_down(0.3)), np.eye(4)]
    folder = write_bop_folder(tmp_path / "bop", frames, poses, object_id="00015")
    replay = ReplayCamera(folder)
    with replay:
        assert len(replay) == 2
        for frame, T in zip(frames, poses, strict=True):
            back = replay.read()
            np.testing.assert_array_equal(back.depth_m, frame.depth_m)
            np.testing.assert_array_equal(back.rgb, frame.rgb)
            np.testing.assert_allclose(back.K, frame.K)
            assert back.t_s == frame.t_s
            np.testing.assert_allclose(replay.ground_truth(replay.last_frame_id)["15"], T,
                                       atol=1e-12)
        with pytest.raises(ReplayFinished):
            replay.read()


def test_bop_errors_are_clear(box_scene, tmp_path):
    with sim_camera(box_scene) as camera:
        frame = camera.read()
    with pytest.raises(ValueError, match="1 poses for 2 frames"):
        write_bop_folder(tmp_path / "a", [frame, frame], [np.eye(4)])
    with pytest.raises(FileNotFoundError, match="not a BOP scene"):
        ReplayCamera(tmp_path).connect()
