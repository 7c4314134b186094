"""The search on a stall: its paths (twist sweep, spiral), trigger and end, and its loop."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from control_fakes import DecodingStrain, FakeArm, FakeTactile, HoleWorld, task_frame

from estac.control.adaptive import SEARCH
from estac.control.insertion import InsertionConfig, run_insertion
from estac.control.safety import StopReason
from estac.control.search import SearchConfig, SpiralSearch, spiral_offset_m, twist_offset_rad

PITCH_M, RADIUS_M = 0.0005, 0.0035


def _path(arcs_m):
    return np.array([spiral_offset_m(s, PITCH_M, RADIUS_M) for s in arcs_m])


def test_the_spiral_starts_at_the_centre_and_stays_within_its_radius():
    out_m = RADIUS_M**2 / (2 * PITCH_M / (2 * math.pi))  # arc length of one way out
    points = _path(np.linspace(0.0, 3 * out_m, 20000))
    radius = np.hypot(points[:, 0], points[:, 1])
    assert radius[0] == 0.0
    assert radius.max() <= RADIUS_M + 1e-9
    assert radius.max() > 0.99 * RADIUS_M  # it does reach the radius ...
    assert np.hypot(*_path([2 * out_m])[0]) < 1e-9  # ... and comes back to the centre
    steps = np.hypot(*np.diff(points, axis=0).T)
    assert steps.max() < 5 * (3 * out_m / 20000)  # continuous: no jump for the step limit


def test_the_spiral_turns_are_one_pitch_apart():
    # along +x (phi = 2 pi n) the radius is n pitches
    a = PITCH_M / (2 * math.pi)
    for n in (1, 2, 5):
        phi = 2 * math.pi * n
        x, z = _path([a * phi * phi / 2])[0]
        assert x == pytest.approx(n * PITCH_M, rel=1e-9) and abs(z) < 1e-12


def _feed(search, times_s, ys_m, strain_px=0.0, entered=True):
    """The offsets for estimates that have the insertion axis at ``ys_m`` and nothing else."""
    thetas = np.zeros((len(ys_m), 6))
    thetas[:, 1] = ys_m
    return np.array([search.offset(t, theta, strain_px, math.nan, entered)
                     for t, theta in zip(times_s, thetas, strict=True)])


def test_no_search_while_the_insertion_advances():
    search = SpiralSearch(SearchConfig())
    t = np.arange(0.0, 120.0, 1 / 15)
    offsets = _feed(search, t, 0.0001 * t)  # 0.1 mm/s: 2 mm per window
    assert not offsets.any() and search.searches == 0


def test_a_stall_starts_a_slow_twist_sweep_then_a_spiral_and_progress_ends_it():
    config = SearchConfig()
    search = SpiralSearch(config)
    dt = 1 / 15
    sweep_s = 4 * config.twist_range_rad / config.twist_speed_rad_s
    t = np.arange(0.0, config.stall_window_s + sweep_s + 60.0, dt)
    offsets = _feed(search, t, np.full(t.size, 0.0004))  # stalled from the start
    assert search.searching and search.searches == 1
    twisting = np.flatnonzero(offsets[:, 4] != 0)
    assert t[twisting[0]] == pytest.approx(config.stall_window_s, abs=1.5)
    assert np.abs(offsets[:, 4]).max() == pytest.approx(config.twist_range_rad, rel=1e-3)
    assert np.abs(np.diff(offsets[:, 4])).max() <= 1.001 * config.twist_speed_rad_s * dt
    lateral = np.hypot(offsets[:, 0], offsets[:, 2])
    moving = np.flatnonzero(lateral > 0)
    assert t[moving[0]] > t[twisting[-1]]  # the spiral follows the sweep ...
    assert offsets[moving[0] - 1, 4] == pytest.approx(0.0, abs=1e-3)  # ... back at no twist
    assert not offsets[:, [1, 3, 5]].any()
    steps = np.hypot(*np.diff(offsets[:, [0, 2]], axis=0).T)
    assert steps[moving[30] :].max() <= 1.05 * config.speed_m_s * dt  # slow, after its first turn
    # the tip drops in: the insertion estimate advances, and the offset stays where it was
    t2 = t[-1] + dt * np.arange(1, 600)
    ys = 0.0004 + 0.0002 * (t2 - t[-1])
    after = _feed(search, t2, ys)
    assert not search.searching
    held = after[np.flatnonzero(ys > 0.0004 + config.progress_m)[0] :]
    np.testing.assert_array_equal(held, held[:1].repeat(len(held), axis=0))
    assert np.hypot(held[0, 0], held[0, 2]) > 0


def test_with_keep_spiral_contact_an_edge_met_on_the_spiral_keeps_the_offset():
    config = SearchConfig(keep_spiral_contact=True)
    search = SpiralSearch(config)
    dt = 1 / 15
    sweep_s = 4 * config.twist_range_rad / config.twist_speed_rad_s
    t = np.arange(0.0, config.stall_window_s + sweep_s + 20.0, dt)
    before = _feed(search, t, np.full(t.size, 0.0004))  # 20 s along the spiral
    reached = before[-1]
    assert search.searching and np.hypot(reached[0], reached[2]) > 0
    t2 = t[-1] + dt * np.arange(1, 30)  # the tip meets the opening's edge
    pressed = _feed(search, t2, np.full(t2.size, 0.0004), strain_px=config.contact_px + 1)
    assert not search.searching
    np.testing.assert_allclose(pressed, np.repeat([reached], len(pressed), axis=0), atol=1e-5)
    t3 = t2[-1] + dt * np.arange(1, round((config.stall_window_s + 5.0) / dt))
    _feed(search, t3, np.full(t3.size, 0.0004))  # stalled again: a new search, from there
    assert search.searching and search.searches == 2


def _contact_in_the_sweep(search, config, dt, entered):
    """Stalled, 10 s into the twist sweep, then a contact; returns the time after it."""
    t = np.arange(0.0, config.stall_window_s + 10.0, dt)
    before = _feed(search, t, np.full(t.size, 0.0004), entered=entered)
    assert search.searching and before[-1, 4] > 0
    t2 = t[-1] + dt * np.arange(1, 30)
    pressed = _feed(search, t2, np.full(t2.size, 0.0004), config.contact_px + 1, entered)
    assert not search.searching and not pressed.any()  # back where the search began
    return t2[-1]


@pytest.mark.parametrize("keep_spiral_contact", [False, True])
def test_a_contact_in_the_twist_sweep_once_entered_ends_the_search_for_good(
        keep_spiral_contact):
    # a key already in its keyway, pressing on something: the ESC alone goes on
    config = SearchConfig(keep_spiral_contact=keep_spiral_contact)
    search = SpiralSearch(config)
    dt = 1 / 15
    t_s = _contact_in_the_sweep(search, config, dt, entered=True)
    t3 = t_s + dt * np.arange(1, 900)  # free and stalled again
    after = _feed(search, t3, np.full(t3.size, 0.0004))
    assert search.searches == 1 and not after.any()


def test_with_keep_spiral_contact_the_face_met_in_the_twist_sweep_drops_the_sweep():
    # not entered, the contact is the face's: later stalls search the spiral alone
    config = SearchConfig(keep_spiral_contact=True)
    search = SpiralSearch(config)
    dt = 1 / 15
    t_s = _contact_in_the_sweep(search, config, dt, entered=False)
    t3 = t_s + dt * np.arange(1, round((config.stall_window_s + 20.0) / dt))
    after = _feed(search, t3, np.full(t3.size, 0.0004), entered=False)
    assert search.searching and search.searches == 2
    assert not after[:, 4].any() and np.hypot(after[-1, 0], after[-1, 2]) > 0

def _stall_on_a_face(search, config, dt, face_y_m=0.0009):
    """A stall on a face: the insertion dither (0.7 Hz) bottoms on it with a strain each time;
    returns the times and the measured tip's depths after the search has begun."""
    t = np.arange(0.0, config.stall_window_s + 5.0, dt)
    tip_y = np.minimum(0.0006 + 0.0005 * np.sin(2 * math.pi * 0.7 * t), face_y_m)
    theta = np.zeros(6)
    theta[1] = 0.0004
    for t_s, y_m in zip(t, tip_y, strict=True):  # the gel feels the face 0.1 mm before it
        search.offset(t_s, theta, 3.5 if y_m >= face_y_m - 0.0001 else 0.0, y_m)
    assert search.searching
    return t[-1], theta


def test_deeper_than_the_face_with_no_strain_holds_the_path_then_it_goes_on():
    config = SearchConfig(hold_s=2.0)
    search = SpiralSearch(config)
    dt = 1 / 15
    t_s, theta = _stall_on_a_face(search, config, dt)
    before = search.offset(t_s + dt, theta, 0.0, 0.0004)  # above the face: the path moves
    moving = search.offset(t_s + 2 * dt, theta, 0.0, 0.0009)  # at the face, unfelt: moves on
    assert np.abs(moving - before).max() > 0 and search.holds == 0
    held = [search.offset(t_s + k * dt, theta, 0.0, 0.001) for k in range(3, 31)]  # 1.9 s
    assert search.holds == 1
    np.testing.assert_array_equal(held, np.repeat([held[0]], len(held), axis=0))
    later = [search.offset(t_s + k * dt, theta, 0.0, 0.001) for k in range(33, 40)]
    assert np.abs(later[-1] - held[0]).max() > 0  # no progress after hold_s: it goes on ...
    assert search.holds == 1  # ... and holds again only once a face has been felt again


def test_a_hold_goes_on_while_nothing_is_felt_up_to_max_hold_s():
    config = SearchConfig(hold_s=2.0, max_hold_s=5.0)
    dt = 1 / 15
    free = SpiralSearch(config)  # over the opening: no strain through the hold
    t_s, theta = _stall_on_a_face(free, config, dt)
    path = np.array([free.offset(t_s + k * dt, theta, 0.0, 0.001) for k in range(1, 91)])
    assert free.holds == 1
    moved = np.flatnonzero(np.abs(path - path[0]).max(axis=1) > 0)
    assert moved[0] * dt == pytest.approx(5.0, abs=2 * dt)  # held to max_hold_s, then on
    felt = SpiralSearch(config)  # a strain in the hold (the face again): ends at hold_s
    t_s, theta = _stall_on_a_face(felt, config, dt)
    path = np.array([felt.offset(t_s + k * dt, theta, 3.5 if k == 10 else 0.0, 0.001)
                     for k in range(1, 91)])
    moved = np.flatnonzero(np.abs(path - path[0]).max(axis=1) > 0)
    assert felt.holds == 1 and moved[0] * dt == pytest.approx(2.0, abs=2 * dt)


def test_a_strain_felt_drawn_back_from_the_face_is_no_face_and_never_holds():
    # drawn back past the dither's centre, the gel shows a strain too; the next frame is
    # deeper than that, with none, and is no opening
    config = SearchConfig(hold_s=2.0)
    search = SpiralSearch(config)
    dt = 1 / 15
    t_s, theta = _stall_on_a_face(search, config, dt)
    drawn_back_m = theta[1] - 0.0003
    path = [search.offset(t_s + dt, theta, 3.5, drawn_back_m)]
    path += [search.offset(t_s + k * dt, theta, 0.0, drawn_back_m + 0.0001) for k in range(2, 9)]
    assert search.holds == 0 and np.abs(path[-1] - path[0]).max() > 0


def test_without_hold_s_the_path_never_holds():
    config = SearchConfig()
    search = SpiralSearch(config)
    dt = 1 / 15
    t_s, theta = _stall_on_a_face(search, config, dt)
    path = [search.offset(t_s + k * dt, theta, 0.0, 0.001) for k in range(1, 20)]
    assert search.holds == 0 and np.abs(path[-1] - path[0]).max() > 0


def test_the_twist_sweep_is_a_triangle_that_ends_at_zero():
    r, v = math.radians(12), math.radians(0.5)
    assert twist_offset_rad(0.0, r, v) == 0.0
    assert twist_offset_rad(r / v, r, v) == pytest.approx(r)
    assert twist_offset_rad(3 * r / v, r, v) == pytest.approx(-r)
    assert twist_offset_rad(4 * r / v, r, v) == 0.0 == twist_offset_rad(10 * r / v, r, v)
    path = np.array([twist_offset_rad(t, r, v) for t in np.linspace(0, 4 * r / v, 5000)])
    assert np.abs(np.diff(path)).max() <= 1.001 * v * (4 * r / v) / 4999


@pytest.mark.parametrize(
    ("name", "value"),
    [("stall_window_s", 0.0), ("progress_m", -1e-4), ("pitch_m", math.nan), ("speed_m_s", 0.0),
     ("pitch_m", 0.01), ("max_travel_m", 0.003), ("hold_s", -1.0), ("hold_s", math.inf),
     ("max_hold_s", -2.0)],
)  # fmt: skip
def test_config_validation_names_the_field(name, value):
    with pytest.raises(ValueError, match=name):
        SearchConfig(**{name: value})


def _run_on_flat_face(search: SearchConfig | None):
    # a flat face around a hole with a narrow chamfer, the start 2 mm off: nothing funnels
    # the tip from there
    world = HoleWorld(x_hole_m=0.002, clearance_m=0.0005, chamfer_m=0.0005, seed=2)
    arm, tactile = FakeArm(world), FakeTactile(world)
    config = InsertionConfig(depth_m=world.depth_m, timeout_s=500.0, search=search)
    with arm, tactile:
        result = run_insertion(arm, tactile, config, task_frame(), strain_factory=DecodingStrain)
    return result, world, arm


def test_the_paper_esc_stays_on_a_flat_face():
    result, world, _ = _run_on_flat_face(None)
    assert result.reason is StopReason.TIMEOUT
    assert abs(world.theta_tip[0] - world.x_hole_m) > world.clearance_m


def test_the_search_finds_the_hole_off_a_flat_face_and_the_arm_stops():
    result, world, arm = _run_on_flat_face(SearchConfig())
    assert result.reason is StopReason.SUCCESS
    assert abs(world.theta_tip[0] - world.x_hole_m) <= world.clearance_m
    assert result.strain_px.max() < 15.0
    assert arm.calls[-1] == "stop"


def test_esc_adaptive_faster_search_finds_the_hole_off_a_flat_face_sooner():
    slow, _, _ = _run_on_flat_face(SearchConfig())
    result, world, arm = _run_on_flat_face(SEARCH)
    assert result.reason is StopReason.SUCCESS
    assert abs(world.theta_tip[0] - world.x_hole_m) <= world.clearance_m
    assert result.t_s[-1] < slow.t_s[-1]
    assert arm.calls[-1] == "stop"


@dataclass
class SlopingAwayWorld(HoleWorld):
    """L2's raised keyhole in one dimension: past its chamfer the face falls away from the
    hole, and ``edge_m`` from the hole the lock ends; beyond it the tip sinks beside the lock,
    as deep as the hole (a false success only ground truth sees)."""

    slope: float = 0.3
    edge_m: float = 0.008

    def surface_y_m(self, x_m: float) -> float:
        error_m = abs(x_m - self.x_hole_m)
        if error_m > self.edge_m:
            return 2 * self.depth_m
        slope_y_m = self.slope * (error_m - self.clearance_m - self.chamfer_m)
        return max(super().surface_y_m(x_m), slope_y_m)


def _run_on_sloping_face(search: SearchConfig):
    world = SlopingAwayWorld(x_hole_m=0.002, clearance_m=0.0005, chamfer_m=0.0005, seed=2,
                             depth_m=0.01)  # fmt: skip
    arm, tactile = FakeArm(world), FakeTactile(world)
    config = InsertionConfig(depth_m=world.depth_m, timeout_s=600.0, search=search)
    with arm, tactile:
        result = run_insertion(arm, tactile, config, task_frame(), strain_factory=DecodingStrain)
    return result, world


def test_unbounded_the_search_follows_a_face_that_slopes_away_over_the_lock_edge():
    result, world = _run_on_sloping_face(SearchConfig(max_travel_m=1.0))
    assert result.reason is StopReason.SUCCESS  # the controller is fooled ...
    assert abs(world.theta_tip[0] - world.x_hole_m) > world.edge_m  # ... beside the lock


def test_the_lateral_travel_is_bounded_so_the_tip_stays_on_the_lock():
    config = SearchConfig()
    result, world = _run_on_sloping_face(config)
    assert result.reason is not StopReason.SUCCESS
    assert abs(world.theta_tip[0] - world.x_hole_m) < world.edge_m
    dither_m = InsertionConfig(depth_m=0.01).esc.b[0]
    reach_m = np.nanmax(np.abs(result.theta_command[:, [0, 2]]))
    assert config.max_travel_m - dither_m <= reach_m <= config.max_travel_m + dither_m + 1e-9


def test_the_bounds_keep_estimate_plus_offset_within_the_travel():
    search = SpiralSearch(SearchConfig(max_travel_m=0.004))
    offset = np.array([0.001, 0.0, -0.003, 0.0, 0.1, 0.0])
    lower, upper = search.estimate_bounds(offset)
    assert np.allclose((lower + offset)[[0, 2]], -0.004)
    assert np.allclose((upper + offset)[[0, 2]], 0.004)
    assert np.isinf(lower[[1, 3, 4, 5]]).all() and np.isinf(upper[[1, 3, 4, 5]]).all()
