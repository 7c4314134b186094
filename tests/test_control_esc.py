"""The extremum seeking law on analytic objectives, its filters, warm-up and start-up."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import pytest

from estac.control.esc import (
    AXES,
    EscConfig,
    ExtremumSeekingController,
    highpass_step,
    lowpass_step,
)

# An offset 6-D bowl whose curvatures give every axis a time constant of a few seconds under
# the paper's gains and dithers (rate = k * 2 c e * b / 2).
TARGET = np.array([0.002, 0.004, -0.0015, 0.05, -0.04, 0.03])
CURVATURE = np.array([1500.0, 1000.0, 1500.0, 2.0, 2.0, 2.0])


def bowl(theta: np.ndarray) -> float:
    return float(np.sum(CURVATURE * (theta - TARGET) ** 2))


def run(
    esc: ExtremumSeekingController,
    objective: Callable[[np.ndarray], float],
    times_s: np.ndarray,
    noise_std: float = 0.0,
    seed: int = 0,
) -> list[np.ndarray]:
    """Sample the objective at each command, as the loop does; returns theta_hat per sample."""
    rng = np.random.default_rng(seed)
    history = []
    for t_s in times_s:
        value = objective(esc.command(t_s)) + rng.normal(0.0, noise_std)
        history.append(esc.update(t_s, value))
    return history


def relative_error(theta_hat: np.ndarray) -> np.ndarray:
    return np.abs(theta_hat - TARGET) / np.abs(TARGET)


def test_paper_preset_has_the_authors_axis_assignment():
    config = EscConfig.paper()
    np.testing.assert_allclose(config.b[:3], [0.0002, 0.0005, 0.0002])
    np.testing.assert_allclose(config.b[3:], math.radians(0.675))
    np.testing.assert_allclose(config.f_hz, [0.9, 0.7, 0.83, 1.05, 1.0, 0.95])
    np.testing.assert_allclose(config.k, [0.7, 1.1, 0.7, 10, 10, 10])
    assert (config.highpass_cutoff_hz, config.lowpass_cutoff_hz) == (0.7, 1.59)
    assert (config.strain_weight_m_per_px, config.warmup_s) == (0.0005, 2.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("dither_amplitude", (0.1,) * 5),
        ("dither_frequency_hz", (1.0, 1.0, 1.0, 1.0, 1.0, -1.0)),
        ("gain", (0.0, 0.0, 0.0, 0.0, 0.0, math.nan)),
        ("lowpass_cutoff_hz", 0.0),
        ("warmup_s", -1.0),
    ],
)
def test_config_validation_names_the_field(field, value):
    paper = EscConfig.paper()
    kwargs = {
        "dither_amplitude": paper.dither_amplitude,
        "dither_frequency_hz": paper.dither_frequency_hz,
        "gain": paper.gain,
        field: value,
    }
    with pytest.raises(ValueError, match=field):
        EscConfig(**kwargs)


def test_command_is_modulated_estimate_and_changes_nothing():
    theta0 = np.array([0.001, 0.0, 0.0, 0.0, 0.1, 0.0])
    esc = ExtremumSeekingController(EscConfig.paper(), theta0)
    np.testing.assert_allclose(esc.command(0.0), theta0)
    t_s = 0.37
    expected = theta0 + esc.config.b * np.sin(2 * np.pi * esc.config.f_hz * t_s)
    np.testing.assert_allclose(esc.command(t_s), expected)
    np.testing.assert_allclose(esc.command(t_s), expected)
    np.testing.assert_allclose(esc.theta_hat, theta0)


@pytest.mark.parametrize(
    ("label", "noise_std", "jitter"),
    [("clean", 0.0, False), ("noisy", 5e-6, False), ("jittered+dropped", 5e-6, True)],
)
def test_converges_on_offset_bowl(label, noise_std, jitter):
    rng = np.random.default_rng(1)
    if jitter:
        dt_s = 1.0 / rng.uniform(9.0, 16.0, 1200)
        dt_s[rng.random(1200) < 0.1] *= 2.0  # dropped frames: every tenth interval doubled
    else:
        dt_s = np.full(1200, 1.0 / 12.0)
    times_s = np.cumsum(dt_s)[np.cumsum(dt_s) < 80.0]
    esc = ExtremumSeekingController(EscConfig.paper())
    start_error = relative_error(esc.theta_hat)
    history = run(esc, bowl, times_s, noise_std)
    final = relative_error(history[-1])
    assert np.all(start_error == 1.0)
    assert np.all(final < 0.1), f"{label}: relative error per axis {final}"
    assert bowl(history[-1]) < 0.01 * bowl(np.zeros(6))


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("axis", range(6), ids=AXES)
def test_demodulated_gradient_sign_per_axis(axis, sign):
    config = EscConfig.paper()
    slope = np.zeros(6)
    slope[axis] = sign * (1.0 if axis < 3 else 0.1)  # like L_insertion: 1 m per m
    esc = ExtremumSeekingController(config)
    times_s = np.arange(0, 12 * 12) / 12.0  # 12 s at 12 Hz
    lowpass = []
    for t_s in times_s:
        esc.update(t_s, float(slope @ esc.command(t_s)))
        lowpass.append(esc.state.lowpass[axis])
    # averaged past the warm-up, the gradient estimate has the slope's sign ...
    assert np.sign(np.mean(lowpass[24:])) == sign
    # ... and the estimate moved downhill on that axis
    assert np.sign(esc.theta_hat[axis]) == -sign


def _downhill_after(axis: int, delay_s: float, rate_hz: float = 15.0) -> float:
    """theta_hat on ``axis`` after 30 s on the slope J = theta[axis] seen ``delay_s`` late."""
    esc = ExtremumSeekingController(EscConfig.paper())
    lag = round(delay_s * rate_hz)
    commands = []
    for k, t_s in enumerate(np.arange(0, 30 * rate_hz) / rate_hz):
        commands.append(esc.command(t_s))
        esc.update(t_s, float(commands[max(0, k - lag)][axis]))
    return float(esc.theta_hat[axis])


def test_a_late_objective_turns_the_gradient_estimate_past_the_high_pass_lead():
    """Demodulation without phase compensation keeps the gradient's sign while the delay's
    phase stays under 90 deg plus the high-pass's lead: for the 1.05 Hz twist dither,
    (90 + atan(0.7 / 1.05)) / (360 * 1.05) = 0.33 s. A frame older than that makes the ESC
    climb the objective (docs/decisions.md, the tactile latency)."""
    alpha = 3
    assert _downhill_after(alpha, delay_s=0.2) < 0.0
    assert _downhill_after(alpha, delay_s=0.47) > 0.0


def _free_advance_mm_per_s(delay_s: float, rate_hz: float = 15.0) -> float:
    """The estimate's speed along the insertion axis (y) on J = -y seen ``delay_s`` late:
    L_insertion far from the target, nothing touching. Measured from 10 to 60 s, past the
    warm-up and the filters' settling."""
    esc = ExtremumSeekingController(EscConfig.paper())
    lag = round(delay_s * rate_hz)
    commands, y_m = [], []
    for k, t_s in enumerate(np.arange(0, 60 * rate_hz + 1) / rate_hz):
        commands.append(esc.command(t_s))
        esc.update(t_s, -float(commands[max(0, k - lag)][1]))
        y_m.append(float(esc.theta_hat[1]))
    return (y_m[round(60 * rate_hz)] - y_m[round(10 * rate_hz)]) / 50.0 * 1000.0


def test_the_free_advance_is_bounded_by_the_dither_and_the_high_pass():
    """With nothing touching, the paper's ESC advances k b |H| cos(45 deg - phase) / 2, where
    the high-pass passes 1/sqrt(2) of the 0.7 Hz dither with a 45 deg lead: 0.1375 mm/s with
    the objective on time, at most 1.1 * 0.5 / (2 sqrt 2) = 0.194 mm/s whatever its delay
    (the best delay cancels the lead, 0.18 s). So in t seconds it travels at most
    0.194 (t - 2) mm (docs/results.md, "The one-axis time and the locks' depths")."""
    assert _free_advance_mm_per_s(0.0) == pytest.approx(0.1375, rel=0.05)
    delays_s = np.arange(0, 8) / 15.0  # 0 to 0.47 s, a frame at a time
    speeds = [_free_advance_mm_per_s(d) for d in delays_s]
    assert max(speeds) <= 0.1945 * 1.03
    assert 0.1 <= delays_s[int(np.argmax(speeds))] <= 0.27


def test_a_clipped_estimate_rests_on_its_bound_and_leaves_it_when_the_slope_turns():
    esc = ExtremumSeekingController(EscConfig.paper())
    lower, upper = np.full(6, -np.inf), np.full(6, np.inf)
    upper[0] = 0.001
    times_s = np.arange(0, 40 * 12) / 12.0
    for t_s in times_s:  # downhill toward +x without end
        esc.update(t_s, -1000.0 * float(esc.command(t_s)[0]))
        esc.clip(lower, upper)
    assert esc.theta_hat[0] == pytest.approx(0.001)  # on the bound, not wound up beyond it
    for t_s in times_s[-1] + times_s[1:60]:  # the slope turns: it leaves the bound at once
        esc.update(t_s, 1000.0 * float(esc.command(t_s)[0]))
        esc.clip(lower, upper)
    assert esc.theta_hat[0] < 0.001 - 1e-4


def test_warmup_holds_theta_hat_for_two_seconds():
    esc = ExtremumSeekingController(EscConfig.paper())
    times_s = 5.0 + np.arange(0, 48) / 12.0  # starts at 5 s: warm-up counts from the first sample
    history = run(esc, lambda theta: 1000.0 * theta[0], times_s)
    in_warmup = times_s - times_s[0] < 2.0
    for theta_hat in np.array(history)[in_warmup]:
        np.testing.assert_array_equal(theta_hat, np.zeros(6))
    assert np.any(esc.state.lowpass != 0.0)  # the filters ran during the warm-up
    assert not np.allclose(history[-1], 0.0)  # and the gains act after it


def test_first_sample_initialises_filters_without_a_kick():
    esc = ExtremumSeekingController(EscConfig.paper())
    esc.update(0.0, 0.25)  # a large objective on the very first sample
    assert esc.state.highpass == 0.0
    np.testing.assert_array_equal(esc.state.lowpass, np.zeros(6))
    esc.update(0.1, 0.25)  # unchanged objective: still nothing to high-pass
    assert esc.state.highpass == 0.0
    np.testing.assert_array_equal(esc.state.lowpass, np.zeros(6))


def test_update_rejects_bad_samples():
    esc = ExtremumSeekingController(EscConfig.paper())
    esc.update(1.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        esc.update(1.1, math.nan)
    with pytest.raises(ValueError, match="increase"):
        esc.update(1.0, 0.0)


def _irregular_times(seed: int, duration_s: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate([[0.0], np.cumsum(rng.uniform(0.0005, 0.0015, int(duration_s / 0.0005)))])


def test_highpass_step_response_matches_first_order():
    tau_s = 1.0 / (2 * np.pi * 0.7)
    times_s = _irregular_times(2, 2.0)
    times_s = times_s[times_s < 2.0]
    y, u_prev, response = 0.0, 0.0, []
    for t_prev, t_s in itertools.pairwise(times_s):
        y = highpass_step(y, 1.0, u_prev, t_s - t_prev, tau_s)
        u_prev = 1.0
        response.append(y)
    analytic = np.exp(-(times_s[1:] - times_s[0]) / tau_s)
    np.testing.assert_allclose(response, analytic, atol=5e-3)


def test_lowpass_step_response_matches_first_order():
    tau_s = 1.0 / (2 * np.pi * 1.59)
    times_s = _irregular_times(3, 1.0)
    times_s = times_s[times_s < 1.0]
    y, response = np.zeros(6), []
    for t_prev, t_s in itertools.pairwise(times_s):
        y = lowpass_step(y, np.ones(6), t_s - t_prev, tau_s)
        response.append(y[0])
    analytic = 1.0 - np.exp(-(times_s[1:] - times_s[0]) / tau_s)
    np.testing.assert_allclose(response, analytic, atol=5e-3)
    # the discrete form is exact for its own recursion: (1 - c)^n on a constant dt
    dt_s = 0.01
    y = np.zeros(6)
    for _ in range(10):
        y = lowpass_step(y, np.ones(6), dt_s, tau_s)
    np.testing.assert_allclose(y, 1.0 - (tau_s / (tau_s + dt_s)) ** 10)
