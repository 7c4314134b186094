"""esc-adaptive's seat test for a start whose depth is uncertain (a vision start): when a tip
reads as seated and when not, and that the paper's ESC still counts the travel from the start."""

from __future__ import annotations

import control_fakes as fakes
import pytest

from estac.control.adaptive import AdaptiveConfig, SeatTest
from estac.control.controllers import CONTROLLERS
from estac.control.insertion import InsertionConfig
from estac.control.safety import SafetyConfig, StopReason

DT_S = 1 / 15
CONFIG = AdaptiveConfig()


def _feed(seat: SeatTest, t0_s: float, seconds: float, y_m, strain_px) -> tuple[float, bool]:
    """Frames for ``seconds`` from ``t0_s``: the tip at ``y_m(t)``, the strain ``strain_px(t)``
    (t from ``t0_s``). Returns the end time and whether the last frame read as seated."""
    seated, k = False, 0
    for k in range(round(seconds / DT_S)):
        t_s = k * DT_S
        seated = seat.seated(t0_s + t_s, strain_px(t_s), y_m(t_s))
    return t0_s + k * DT_S, seated


def _dithered_press(t_s: float) -> float:
    """Pressed on a bottom at the bottom of each insertion dither (0.7 Hz), as the twin's ESC
    presses there: 3.5 px, then nothing."""
    return 3.5 if (t_s * 0.7) % 1.0 < 0.4 else 0.0


def _enter(seat: SeatTest, bottom_m: float) -> float:
    """Felt at 1 mm (the chamfer), then slid in to ``bottom_m`` under the dead band."""
    seat.seated(0.0, 4.0, 0.001)
    t_s, _ = _feed(seat, 0.1, 4.0, lambda t: 0.001 + (bottom_m - 0.001) * min(1.0, t / 4.0),
                   lambda t: 0.0)
    return t_s


def test_a_tip_entered_pressed_and_stalled_reads_as_seated_after_the_window() -> None:
    seat = SeatTest(CONFIG, seat_from_m=0.004, uncertainty_m=0.003)
    t_s = _enter(seat, bottom_m=0.006)
    wiggle = lambda t: 0.006 - 0.0004 * (_dithered_press(t) == 0.0)  # noqa: E731
    t_s, seated = _feed(seat, t_s, 0.9 * CONFIG.seated_window_s, wiggle, _dithered_press)
    assert not seated  # not stalled for a full window yet
    _, seated = _feed(seat, t_s, 0.2 * CONFIG.seated_window_s, wiggle, _dithered_press)
    assert seated


def test_a_tip_creeping_on_a_face_under_light_strain_has_not_entered() -> None:
    """Hovering on a face, the pressed TCP gains a little at a time under light strains:
    3 mm over 200 s is no entry, though the same 3 mm in 10 s is."""
    seat = SeatTest(CONFIG, seat_from_m=-0.01, uncertainty_m=0.008)
    seat.seated(0.0, 4.0, 0.0)
    t_s, _ = _feed(seat, 0.1, 200.0, lambda t: 0.003 * t / 200.0, lambda t: 0.0)
    _, seated = _feed(seat, t_s, 3 * CONFIG.seated_window_s, lambda t: 0.003, _dithered_press)
    assert not seated
    quick = SeatTest(CONFIG, seat_from_m=-0.01, uncertainty_m=0.008)
    quick.seated(0.0, 4.0, 0.0)
    t_s, _ = _feed(quick, 0.1, 10.0, lambda t: 0.003 * t / 10.0, lambda t: 0.0)
    _, seated = _feed(quick, t_s, 1.2 * CONFIG.seated_window_s, lambda t: 0.003,
                      _dithered_press)
    assert seated


def test_a_back_off_starts_the_window_again() -> None:
    """Jammed short of the bottom, the strain near the abort: a tip being backed off is worked
    past what holds it, so the seat waits a whole window from the back-off's end."""
    seat = SeatTest(CONFIG, seat_from_m=0.004, uncertainty_m=0.003)
    t_s = _enter(seat, bottom_m=0.006)
    t_s, _ = _feed(seat, t_s, 0.8 * CONFIG.seated_window_s, lambda t: 0.006, _dithered_press)
    for k in range(3):  # the retreat: 0.2 s drawing the tip back
        assert not seat.seated(t_s + k * DT_S, 10.0, 0.006 - 0.0003 * k, backing_off=True)
    t_s += 3 * DT_S
    t_s, seated = _feed(seat, t_s, 0.9 * CONFIG.seated_window_s, lambda t: 0.0055,
                        _dithered_press)
    assert not seated
    _, seated = _feed(seat, t_s, 0.2 * CONFIG.seated_window_s, lambda t: 0.0055,
                      _dithered_press)
    assert seated


def test_a_tip_pressed_on_a_face_never_reads_as_seated() -> None:
    """The TCP goes on 2 mm into the fingers' compliance, but only as the strain climbs."""
    seat = SeatTest(CONFIG, seat_from_m=-0.01, uncertainty_m=0.003)
    seat.seated(0.0, 4.0, 0.001)
    t_s, _ = _feed(seat, 0.1, 3.0, lambda t: 0.001 + 0.002 * t / 3.0,
                   lambda t: 6.0 + 8.0 * t / 3.0)
    _, seated = _feed(seat, t_s, 3 * CONFIG.seated_window_s, lambda t: 0.003, _dithered_press)
    assert not seated


def test_a_tip_first_felt_deeper_than_any_face_could_lie_has_entered() -> None:
    """A start placed inside the opening: nothing felt until the bottom, 6 mm in, past the
    3 mm the face can lie at and the 2 mm it can give."""
    seat = SeatTest(CONFIG, seat_from_m=0.004, uncertainty_m=0.003)
    t_s, _ = _feed(seat, 0.0, 4.0, lambda t: 0.006 * min(1.0, t / 4.0), lambda t: 0.0)
    _, seated = _feed(seat, t_s, 1.2 * CONFIG.seated_window_s, lambda t: 0.006, _dithered_press)
    assert seated
    shallow = SeatTest(CONFIG, seat_from_m=0.004, uncertainty_m=0.0045)  # 6.5 mm: not past it
    t_s, _ = _feed(shallow, 0.0, 4.0, lambda t: 0.006 * min(1.0, t / 4.0), lambda t: 0.0)
    _, seated = _feed(shallow, t_s, 3 * CONFIG.seated_window_s, lambda t: 0.006, _dithered_press)
    assert not seated


def test_a_stall_short_of_the_seats_least_depth_is_not_a_seat() -> None:
    seat = SeatTest(CONFIG, seat_from_m=0.008, uncertainty_m=0.003)
    t_s = _enter(seat, bottom_m=0.006)
    _, seated = _feed(seat, t_s, 3 * CONFIG.seated_window_s, lambda t: 0.006, _dithered_press)
    assert not seated


def test_a_stall_with_nothing_pressed_is_not_a_seat() -> None:
    seat = SeatTest(CONFIG, seat_from_m=0.004, uncertainty_m=0.003)
    t_s = _enter(seat, bottom_m=0.006)
    _, seated = _feed(seat, t_s, 3 * CONFIG.seated_window_s, lambda t: 0.006, lambda t: 0.0)
    assert not seated


def test_a_tip_still_going_deeper_is_not_seated() -> None:
    seat = SeatTest(CONFIG, seat_from_m=0.004, uncertainty_m=0.003)
    t_s = _enter(seat, bottom_m=0.006)
    creep_m_s = 2 * CONFIG.seated_progress_m / CONFIG.seated_window_s
    _, seated = _feed(seat, t_s, 3 * CONFIG.seated_window_s, lambda t: 0.006 + creep_m_s * t,
                      _dithered_press)
    assert not seated


def test_the_depth_uncertainty_moves_only_the_adaptive_controllers_count() -> None:
    paper = InsertionConfig(depth_m=0.01, depth_uncertainty_m=0.003)
    assert paper.sought_depth_m == 0.01
    adaptive = InsertionConfig(depth_m=0.01, depth_uncertainty_m=0.003, adaptive=CONFIG,
                               safety=SafetyConfig.for_depth(0.013))
    assert adaptive.sought_depth_m == pytest.approx(0.013)
    assert adaptive.seat_from_m == pytest.approx(0.007)
    with pytest.raises(ValueError, match="arena ends"):
        InsertionConfig(depth_m=0.024, depth_uncertainty_m=0.003, adaptive=CONFIG)


def test_seated_is_a_success() -> None:
    assert StopReason.SEATED.is_success


def _run(controller: str, depth_m: float, uncertainty_m: float):
    """The fake hole (5 mm deep, 1.8 mm off the start, so the tip meets its chamfer first) with
    the count ``depth_m`` and its uncertainty; returns the stop and the tip's depth. The fake's
    walls are not physical (a tip that strays out of the clearance deep in the hole is pressed
    at once by the depth it has lost), so its clearance is 1 mm, where the lateral wiggle stays
    in it while pressed on the bottom for the seat's window."""
    world = fakes.HoleWorld(x_hole_m=0.0018, clearance_m=0.001, seed=3)
    config = InsertionConfig(depth_m=depth_m, depth_uncertainty_m=uncertainty_m,
                             timeout_s=120.0, safety=SafetyConfig.for_depth(depth_m))
    with fakes.FakeArm(world) as arm, fakes.RenderedTactile(world) as tactile:
        run = CONTROLLERS[controller](arm, tactile, config, fakes.task_frame(),
                                      lambda sample: None)
    return run.reason, float(world.theta_tip[1])


def test_a_start_placed_inside_the_hole_ends_seated_where_the_paper_esc_cannot_succeed() -> None:
    """The count says 7 mm where the bottom is 5 mm in: the start lay 2 mm inside."""
    reason, tip_m = _run("esc-adaptive", depth_m=0.007, uncertainty_m=0.003)
    assert reason is StopReason.SEATED and tip_m == pytest.approx(0.005, abs=2e-4)
    reason, _ = _run("esc", depth_m=0.007, uncertainty_m=0.003)
    assert not reason.is_success  # pressed on the bottom for the 2 mm it cannot go


def test_a_start_short_of_the_opening_is_seated_where_the_paper_esc_stops_short() -> None:
    """The count says 3.5 mm where the bottom is 5 mm in: the paper's test claims the tip
    1.5 mm short, the seat test goes on to the bottom."""
    reason, tip_m = _run("esc", depth_m=0.0035, uncertainty_m=0.003)
    assert reason is StopReason.SUCCESS and tip_m < 0.004
    reason, tip_m = _run("esc-adaptive", depth_m=0.0035, uncertainty_m=0.003)
    assert reason is StopReason.SEATED and tip_m == pytest.approx(0.005, abs=2e-4)
