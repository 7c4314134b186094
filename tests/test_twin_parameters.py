"""``--twin NAME=VALUE``: the twin's physical parameters changed for a sensitivity run."""

from __future__ import annotations

import mujoco
import pytest

from estac.models.catalogue import get_object
from estac.models.scene import FINGER_JOINTS, ContactConfig, GraspCompliance, SceneConfig
from estac.models.twin_parameters import PARAMETER_NAMES, TwinParameters
from estac.pipeline import run
from estac.pipeline.devices import build_sim_devices


def test_names_parse_into_the_scene_and_the_pins() -> None:
    twin = TwinParameters.parse(["grasp.finger_stiffness_n_m=5000", "contact.friction=0.6",
                                 "pins.preload_n=0.1", "contact.friction=0.8"])
    assert str(twin) == ("grasp.finger_stiffness_n_m=5000.0 contact.friction=0.8 "
                         "pins.preload_n=0.1")  # a name given twice keeps its last value
    config = twin.scene_config()
    assert config.compliance == GraspCompliance(finger_stiffness_n_m=5000.0)
    assert config.contact == ContactConfig(friction=0.8)
    assert TwinParameters().scene_config() == SceneConfig() and str(TwinParameters()) == ""
    lock = get_object("L1")
    changed = twin.object(lock)
    assert {p.preload_n for p in changed.spring_pins} == {0.1}
    assert [p.stiffness_n_per_m for p in changed.spring_pins] == [
        p.stiffness_n_per_m for p in lock.spring_pins]
    peg = get_object("00015")  # no pins: the object itself
    assert twin.object(peg) is peg
    assert "grasp.tilt_stiffness_nm_rad" in PARAMETER_NAMES
    assert not any(name.startswith(("esc", "control")) for name in PARAMETER_NAMES)


@pytest.mark.parametrize(("text", "message"), [
    ("grasp.finger_stiffness_n_m", "expected NAME=VALUE"),
    ("esc.gain=3", "unknown twin parameter 'esc.gain'; known: contact.friction"),
    ("contact.friction=soft", "'soft' is not a finite number"),
    ("contact.friction=nan", "is not a finite number"),
    ("grasp.tilt_stiffness_nm_rad=0", "must be > 0"),
    ("contact.friction=-0.1", "must be >= 0"),
    ("contact.solref_timeconst_s=0.001", "solref_timeconst_s must be >= 2 * timestep_s"),
    ("gelsight.latency_s=-0.1", "must be >= 0"),
    ("gelsight.frame_rate_hz=200", "frame_jitter_s must be in [0, half the period)"),
])
def test_a_bad_parameter_is_refused_naming_the_option(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=r"^--twin") as error:
        TwinParameters.parse([text])
    assert message in str(error.value)


def test_the_world_is_built_with_the_changed_parameters() -> None:
    twin = TwinParameters.parse(["grasp.finger_stiffness_n_m=4000", "pins.stiffness_n_per_m=50"])
    lock = get_object("L1")  # pin tumblers
    with build_sim_devices(lock, 0, twin=twin) as changed, build_sim_devices(lock, 0) as default:
        for devices, finger_n_m, pin_n_m in ((changed, 4000.0, 50.0), (default, 1500.0, 20.0)):
            model = devices.world.model
            for name in FINGER_JOINTS:
                assert model.jnt_stiffness[model.joint(name).id] == finger_n_m
            pins = [j for j in range(model.njnt) if (mujoco.mj_id2name(
                model, mujoco.mjtObj.mjOBJ_JOINT, j) or "").startswith("pin_")]
            assert pins and all(model.jnt_stiffness[j] == pin_n_m for j in pins)


def test_the_gel_camera_delivers_frames_as_late_as_the_twin_says() -> None:
    twin = TwinParameters.parse(["gelsight.latency_s=0.2", "gelsight.latency_s=0.25",
                                 "gelsight.noise_sigma=0"])
    assert twin.gelsight_config(seed=3).latency_s == 0.25
    lock = get_object("L4")
    with build_sim_devices(lock, 0, twin=twin) as late, build_sim_devices(lock, 0) as default:
        ages = []
        for devices in (late, default):
            frame = devices.tactile.read()
            ages.append(devices.world.time_s - frame.t_s)
    assert ages[0] == pytest.approx(0.25, abs=0.01) and ages[1] == pytest.approx(0.03, abs=0.01)


def test_the_pipeline_takes_twin_for_the_twin_only(capsys) -> None:
    base = ["--object", "L4", "--init", "aligned", "--max-time-s", "1"]
    assert run.main([*base, "--twin", "grasp.nothing=1"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "unknown twin parameter" in err
    assert run.main([*base, "--robot", "ur10", "--init", "vision",
                     "--twin", "contact.friction=0.5"]) == 2
    assert "--twin changes the MuJoCo twin: not with --robot ur10" in capsys.readouterr().err
