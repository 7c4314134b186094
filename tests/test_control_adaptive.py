"""esc-adaptive's feed, wedge and strain back-offs and rotation gains: when each acts, how
far, and that the loop with them still commands only what the envelope allows and stops the
arm."""

from __future__ import annotations

import math

import control_fakes as fakes
import numpy as np
import pytest

from estac.control.adaptive import AdaptiveConfig, ContactAdaptation, adaptive_esc
from estac.control.controllers import CONTROLLERS
from estac.control.esc import EscConfig
from estac.control.insertion import InsertionConfig, run_insertion
from estac.control.safety import SafetyConfig, StopReason

DT_S = 1 / 15


def _theta(y_m: float) -> np.ndarray:
    theta = np.zeros(6)
    theta[1] = y_m
    return theta


def _run(adaptation: ContactAdaptation, seconds: float, strain_px: float,
         tip_y_m=lambda y_hat: y_hat) -> tuple[float, list[float]]:
    """Feed the adaptation ``seconds`` of frames; the estimate moves by its shifts and the
    tip at ``tip_y_m(estimate)``. Returns the final estimate and each step's shift."""
    y_hat, shifts = 0.0, []
    for k in range(round(seconds / DT_S)):
        delta = adaptation.shift(k * DT_S, strain_px, _theta(y_hat), _theta(tip_y_m(y_hat)))
        assert np.count_nonzero(delta[[0, 2, 3, 4, 5]]) == 0  # only the insertion axis
        y_hat += delta[1]
        shifts.append(delta[1])
    return y_hat, shifts


def test_nothing_felt_feeds_the_estimate_at_the_free_feed() -> None:
    config = AdaptiveConfig()
    y_hat, _ = _run(ContactAdaptation(config, depth_m=0.02), 3.0, strain_px=0.0)
    assert y_hat == pytest.approx(3.0 * config.free_feed_m_s, rel=0.03)


def test_a_felt_strain_stops_the_feed() -> None:
    y_hat, _ = _run(ContactAdaptation(AdaptiveConfig(), depth_m=0.02), 3.0, strain_px=3.2)
    assert y_hat == 0.0


def test_after_a_felt_strain_the_feed_waits_until_the_tip_is_past_it() -> None:
    config = AdaptiveConfig()
    adaptation = ContactAdaptation(config, depth_m=0.02)
    adaptation.shift(0.0, 0.0, _theta(0.0), _theta(0.0))
    assert adaptation.shift(0.1, 4.0, _theta(0.002), _theta(0.002))[1] == 0.0  # felt at 2 mm
    for k, tip_y_m in enumerate((0.0025, 0.0029, 0.0015)):  # wiggling, not yet 1 mm past it
        assert adaptation.shift(0.2 + 0.1 * k, 0.0, _theta(tip_y_m), _theta(tip_y_m))[1] == 0.0
    fed = adaptation.shift(0.5, 0.0, _theta(0.0031), _theta(0.0031))[1]
    assert fed == pytest.approx(0.1 * config.free_feed_m_s)


def test_once_engaged_the_feed_goes_on_under_a_light_strain() -> None:
    config = AdaptiveConfig()
    adaptation = ContactAdaptation(config, depth_m=0.02)
    assert adaptation.shift(0.0, 4.0, _theta(0.001), _theta(0.001))[1] == 0.0  # first felt
    short = 0.001 + config.engaged_m - 0.0001  # on the face or its slope: not yet engaged
    assert adaptation.shift(0.1, 4.0, _theta(short), _theta(short))[1] == 0.0
    deep = 0.001 + config.engaged_m + 0.0001  # in the opening, rubbing its walls
    fed = adaptation.shift(0.2, 4.0, _theta(deep), _theta(deep))[1]
    assert fed == pytest.approx(0.1 * config.engaged_feed_m_s)
    hard = config.engaged_feed_px  # pressed as hard as this: the ESC alone acts
    assert adaptation.shift(0.3, hard, _theta(deep), _theta(deep))[1] == 0.0
    lead = deep + config.max_lead_m + 0.0001  # the tip no longer follows
    assert adaptation.shift(0.4, 4.0, _theta(lead), _theta(deep))[1] == 0.0

def test_a_tip_that_does_not_follow_stops_the_feed() -> None:
    config = AdaptiveConfig()
    y_hat, _ = _run(ContactAdaptation(config, depth_m=0.02), 5.0, strain_px=0.0,
                    tip_y_m=lambda _: 0.0)  # blocked at the start, and the gel feels nothing
    assert config.max_lead_m <= y_hat <= config.max_lead_m + config.free_feed_m_s * DT_S


def test_the_feed_stops_at_full_depth() -> None:
    y_hat, _ = _run(ContactAdaptation(AdaptiveConfig(), depth_m=0.002), 5.0, strain_px=0.0)
    assert y_hat == pytest.approx(0.002)


def test_a_wedge_backs_the_estimate_off_at_its_speed_a_bounded_number_of_times() -> None:
    config = AdaptiveConfig()
    adaptation = ContactAdaptation(config, depth_m=0.02)
    pressed_px = (config.wedged_px + config.retreat_px) / 2  # a wedge, not yet a retreat
    y_hat, shifts = _run(adaptation, 200.0, strain_px=pressed_px, tip_y_m=lambda _: 0.0)
    assert adaptation.back_offs == config.max_back_offs
    assert y_hat == pytest.approx(-config.max_back_offs * config.back_off_m)
    assert min(shifts) >= -config.back_off_speed_m_s * DT_S - 1e-12
    first = next(k for k, s in enumerate(shifts) if s < 0)  # the wedge needs a full window
    assert first * DT_S >= 0.95 * config.wedge_window_s


def test_progress_under_strain_is_no_wedge() -> None:
    config = AdaptiveConfig()
    adaptation = ContactAdaptation(config, depth_m=0.02)
    pressed_px = (config.wedged_px + config.retreat_px) / 2
    y_hat = 0.0
    for k in range(300):  # 20 s pressed as a wedge is, but the tip gains 0.1 mm/s
        y_hat += adaptation.shift(k * DT_S, pressed_px, _theta(y_hat),
                                  _theta(1e-4 * k * DT_S))[1]
    assert adaptation.back_offs == 0 and y_hat == 0.0


def test_a_strain_near_the_abort_backs_off_at_once_whatever_the_progress() -> None:
    config = AdaptiveConfig()
    adaptation = ContactAdaptation(config, depth_m=0.02)
    y_hat, shifts = _run(adaptation, 2.0, strain_px=config.retreat_px,
                         tip_y_m=lambda y: y)  # the tip follows: no wedge
    assert adaptation.retreats >= 1 and adaptation.back_offs == 0
    assert shifts[0] == 0.0  # from the next frame on, faster than a wedge's back-off
    assert shifts[1] == pytest.approx(-config.retreat_speed_m_s * DT_S)
    assert config.retreat_speed_m_s > config.back_off_speed_m_s
    assert y_hat <= -config.back_off_m + 1e-12


def test_just_below_the_retreat_strain_nothing_backs_off() -> None:
    config = AdaptiveConfig()
    adaptation = ContactAdaptation(config, depth_m=0.02)
    y_hat, _ = _run(adaptation, 2.0, strain_px=config.retreat_px - 0.1, tip_y_m=lambda y: y)
    assert adaptation.retreats == 0 and y_hat == 0.0


def test_adaptive_esc_scales_the_rotation_gains_only() -> None:
    paper = EscConfig.paper()
    scaled = adaptive_esc(paper, AdaptiveConfig(rotation_gain_scale=3.0))
    assert scaled.gain[:3] == paper.gain[:3]
    assert scaled.gain[3:] == pytest.approx([3.0 * k for k in paper.gain[3:]])
    assert (scaled.dither_amplitude, scaled.dither_frequency_hz) == (
        paper.dither_amplitude, paper.dither_frequency_hz)


@pytest.mark.parametrize(("name", "value"), [("free_feed_m_s", 0.0), ("wedged_px", math.nan),
                                             ("max_back_offs", 1.5)])
def test_config_validation_names_the_field(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"AdaptiveConfig.{name}"):
        AdaptiveConfig(**{name: value})


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_esc_adaptive_inserts_and_commands_only_within_the_envelope(seed: int) -> None:
    """Property over seeded worlds: every command is inside the arena and within a step of
    the last, and the arm is stopped at the end (the envelope is unchanged around it)."""
    rng = np.random.default_rng(seed)
    world = fakes.HoleWorld(x_hole_m=float(rng.uniform(-0.0015, 0.0015)), seed=seed)
    # through the real strain estimator, on rendered gel images
    arm, tactile = fakes.FakeArm(world), fakes.RenderedTactile(world)
    safety = SafetyConfig()
    config = InsertionConfig(depth_m=world.depth_m, timeout_s=120.0, safety=safety)
    seen = []
    with arm, tactile:
        outcome = CONTROLLERS["esc-adaptive"](arm, tactile, config, fakes.task_frame(),
                                              seen.append)
    assert outcome.reason is StopReason.SUCCESS
    commands = np.array([s.theta_command for s in seen if np.isfinite(s.theta_command).all()])
    lower, upper = safety.arena()
    assert np.all(commands >= lower - 1e-12) and np.all(commands <= upper + 1e-12)
    assert np.all(np.abs(np.diff(commands, axis=0)) <= safety.step_limit() + 1e-12)
    assert arm.calls[-1] == "stop"


def test_the_feed_shortens_an_aligned_insertion_in_the_fake_hole() -> None:
    """Simulated seconds, same world and seed, started aligned: nothing is felt until the
    bottom, which the paper's ESC crawls to. The fake's walls are not physical (a tip that
    strays out of the clearance deep in the hole is pressed at once by the depth it has
    lost), so only a start both controllers insert from is compared; the twin's protocols
    are ``estac-experiment``'s (docs/results.md)."""
    durations = {}
    for adaptive in (None, AdaptiveConfig()):
        world = fakes.HoleWorld(x_hole_m=0.0, seed=5)
        with fakes.FakeArm(world) as arm, fakes.FakeTactile(world) as tactile:
            result = run_insertion(
                arm, tactile, InsertionConfig(depth_m=world.depth_m, timeout_s=120.0,
                                              adaptive=adaptive),
                fakes.task_frame(), strain_factory=fakes.DecodingStrain)
        assert result.reason is StopReason.SUCCESS
        durations[adaptive is not None] = result.duration_s
    assert durations[True] < durations[False] / 3
