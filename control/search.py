"""Spiral search over a face that does not funnel: an extension beyond the paper.

The paper's ESC finds the hole only where the face guides the tip toward it: its lateral
dither (0.2 mm) sees a gradient only within a dither of the hole's edge, and on a flat face
(L3) or one sloping away (L2) a start 1.9-2.5 mm off stays on the face (the paper says so of
both locks). There the ESC settles into a hover: pushing further along the insertion axis
raises the strain (lambda = 0.5 mm per px), so the tip only grazes the face at the bottom of
each insertion dither, and the estimate of the insertion axis stops advancing.

The same hover stops a key that is on its keyway but turned about the insertion axis (the
one-axis protocol's 10 deg twists of L1 and L3): the ESC's 0.675 deg twist dither finds no
gradient there either.

``SpiralSearch`` watches for exactly that stall and then offsets the command: first a sweep
of the twist, +-12 deg around where it stalled, then an Archimedean spiral of the lateral
position, out to 3.5 mm and back, and so on; each slowly enough for the ESC to push the tip
in once it is aligned with the opening (there nothing resists, so the estimate advances again
at about 0.3 mm/s). That progress ends the search, and the offset it had reached is kept.
Strain ends it for good: a key already in its keyway, stalled on a pin, must not be turned
or dragged (the strain abort would stop the run). With ``keep_spiral_contact``
(esc-adaptive), a strain met on the spiral instead ends the search where it is, as progress
does: on a face, a strain the lateral path meets is the opening's edge; a later stall
searches again around it. There a strain met in the twist sweep before the tip has entered
anything (``entered``: esc-adaptive's engaged) is the face's too, not a key's in its keyway:
the path goes back to the centre and later searches leave the sweep out. Ended for good
instead, 7 of 12 failed vision starts traced had no search left after a press of 6.0-6.3 px
on the face or the opening's edge (00340 not chamfered, 1.5-3.7 mm off: 5 of 5).

With ``hold_s`` (esc-adaptive), the path also holds still where the tip found no face: a
frame with no strain with the measured tip ``face_margin_m`` deeper than it got the last
time the face was felt, pressed (the tip past the ESC's estimate, the insertion dither's
centre). On a face each bottom of the insertion dither (0.7 Hz) shows a
strain and goes no deeper; over the opening the tip goes deeper with none, a second or so
before the ESC's estimate has gained enough to end the search. Held there for ``hold_s``,
the ESC pushes the tip in; without progress the path goes on, and only a strain felt again
(the face found again) lets it hold once more, so a face that slopes down into the opening
costs one hold per touch at most. The holds let the path move faster than the ESC's
engagement alone allows. With ``max_hold_s`` a hold in which no strain has been felt goes on,
until the first strain or ``max_hold_s``: over the opening the tip meets nothing, and the ESC
alone gains only 0.1-0.15 mm/s there (esc-adaptive's feed is off once the face is felt). A 2 s
hold over L3's keyway (random start #23) gained the estimate 0.28 mm of the 0.3 mm that ends
the search, and the path moved on for another 340 s. On a face the insertion dither's next
bottom shows a strain within its 1.4 s period, so a hold there still ends at ``hold_s``.

The lateral travel is bounded, search and ESC together, to ``max_travel_m`` from the start
(:meth:`SpiralSearch.estimate_bounds`): a search that has moved the tip onto a face sloping
away from the opening (L2's raised keyhole) leaves the ESC to follow the slope, and
unbounded it followed it over the lock's edge, where the tip sank beside the lock to full
"depth" and the run reported a false success.
The ESC itself is unchanged and keeps running throughout; the search only adds the offset to
its command. It is the classic blind peg-in-hole search, triggered by the ESC's own stall.

Pure: no clock, no I/O; time and the ESC's estimate are arguments.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

_X, _Y, _Z, _TWIST = 0, 1, 2, 4  # theta: x and z lateral, y the insertion axis, beta about it


@dataclass(frozen=True)
class SearchConfig:
    """When a search starts and how it moves; metres and seconds, task frame."""

    stall_window_s: float = 20.0  # no progress over this long is a stall ...
    progress_m: float = 0.0003  # ... progress being the insertion estimate gaining this much
    pitch_m: float = 0.0005  # between the spiral's turns: under a tip's width
    speed_m_s: float = 0.0003  # along the spiral: the ESC needs ~1 s over a hole to engage
    max_radius_m: float = 0.0035  # covers the paper's 2.5 mm perturbations and some drift
    twist_range_rad: float = math.radians(12.0)  # covers the paper's 10 deg and some drift
    twist_speed_rad_s: float = math.radians(0.5)  # ~8 s across a keyway's +-2 deg of play
    contact_px: float = 6.0  # strain that ends searching: twice the dead band
    max_travel_m: float = 0.0045  # lateral (x, z) reach from the start: the spiral and 1 mm
    hold_s: float = 0.0  # the path holds this long where no face was felt (0: never holds)
    max_hold_s: float = 0.0  # ... and on while no strain is felt, up to this long (at or
    # below hold_s: never on)
    face_margin_m: float = 0.00005  # ... the tip this much deeper than it got on the face
    keep_spiral_contact: bool = False  # a strain met on the spiral keeps the offset reached

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            may_be_zero = item.name in ("hold_s", "max_hold_s", "keep_spiral_contact")
            if not (math.isfinite(value) and (value > 0.0 or (may_be_zero and value == 0.0))):
                bound = ">= 0" if may_be_zero else "> 0"
                raise ValueError(f"SearchConfig.{item.name} must be finite and {bound}, "
                                 f"got {value}")
        if self.pitch_m > self.max_radius_m:
            raise ValueError("SearchConfig.pitch_m must not exceed max_radius_m")
        if self.max_travel_m < self.max_radius_m:
            raise ValueError("SearchConfig.max_travel_m must be at least max_radius_m")


def twist_offset_rad(elapsed_s: float, range_rad: float, speed_rad_s: float) -> float:
    """The twist sweep ``elapsed_s`` after it began: 0 -> +range -> -range -> 0 at
    ``speed_rad_s``, a triangle wave (continuous); 0 after its ``4 range / speed``."""
    s = speed_rad_s * elapsed_s
    if s >= 4.0 * range_rad:
        return 0.0
    if s <= range_rad:
        return s
    return 2.0 * range_rad - s if s <= 3.0 * range_rad else s - 4.0 * range_rad


def spiral_offset_m(arc_m: float, pitch_m: float, max_radius_m: float) -> tuple[float, float]:
    """(x, z) at arc length ``arc_m`` along an Archimedean spiral out to ``max_radius_m``,
    back in and out again (continuous, so the step limit never cuts a jump).

    r = a phi with a = pitch / 2 pi; the arc length from the centre is ~ a phi^2 / 2, which
    makes the path faster than ``arc_m`` says within its first turn (0.4 mm of arc at a
    0.5 mm pitch) and true to 5 % after it.
    """
    a = pitch_m / (2.0 * math.pi)
    out_m = max_radius_m * max_radius_m / (2.0 * a)  # arc length of one way out
    s = math.fmod(arc_m, 2.0 * out_m)
    s = s if s <= out_m else 2.0 * out_m - s
    phi = math.sqrt(2.0 * s / a)
    return a * phi * math.cos(phi), a * phi * math.sin(phi)


class SpiralSearch:
    """Stall watch and search path: feed it each ESC estimate and strain, add its offset to
    the command.

    The path has its own clock, which runs while a stall lasts; progress ends the search,
    and the offset reached becomes the centre of any later search, whose path starts afresh.
    A stall does not count while the strain is above ``contact_px``. Strain above it
    during a search means the tip presses on something it is already engaged with (a key in
    its keyway, stalled on a pin, that the sweep turns): the offset returns to the centre and
    no search starts again, so the ESC goes on as the paper's. With ``keep_spiral_contact``
    it does so only in the twist sweep, once the tip has ``entered`` (the module's
    docstring says what it does otherwise).
    """

    def __init__(self, config: SearchConfig) -> None:
        self.config = config
        self._centre = np.zeros(6)  # where the path is laid around
        self._path_s = 0.0  # the path's clock: how far along it the offset is
        self._history: deque[tuple[float, float]] = deque()  # (t_s, theta_hat y) of the window
        self._t_prev_s: float | None = None  # last sample while searching
        self._stall_y_m = 0.0
        self._disabled = False  # a contact ended the search for good
        self._sweep_dropped = False  # a contact on the face dropped the twist sweep for good
        self._face_y_m: float | None = None  # the tip's deepest, the last time a strain was felt
        self._pressing = False  # whether the last frame felt a strain
        self._hold_until_s: float | None = None  # the path holds until then (no face was felt)
        self._hold_longest_s = 0.0  # ... or on, while nothing is felt, until then
        self._felt_in_hold = False  # a strain was felt since the hold began
        self.searches = 0  # how many stalls have started a search
        self.holds = 0  # how often the path held where no face was felt

    @property
    def searching(self) -> bool:
        return self._t_prev_s is not None

    def offset(self, t_s: float, theta_hat: NDArray, strain_px: float,
               tip_y_m: float = math.nan, entered: bool = True) -> NDArray:
        """The offset (6,) to add to the ESC's command at ``t_s``, given its estimate, the
        strain just measured, the measured tip along the axis (NaN: unknown, never holds)
        and whether the tip has entered something past where it first touched (with
        ``keep_spiral_contact``: until then a contact in the twist sweep is the face's).
        Times must not decrease."""
        y_m = float(theta_hat[_Y])
        if self._disabled:
            return self._centre.copy()
        face_missing = self._face_missing(strain_px, tip_y_m, y_m)
        if self._t_prev_s is None:
            if strain_px > self.config.contact_px:
                self._history.clear()  # a stall while pressing on something is no hover
            else:
                self._watch(t_s, y_m)
        elif y_m > self._stall_y_m + self.config.progress_m:  # engaged: keep where it is
            self._centre, self._path_s = self._along_path(), 0.0
            self._stop()
        elif strain_px > self.config.contact_px and self._keeps_contact():
            self._centre, self._path_s = self._along_path(), 0.0  # the opening's edge, met
            self._stop()
        elif strain_px > self.config.contact_px and self.config.keep_spiral_contact and not entered:
            self._path_s, self._sweep_dropped = 0.0, True  # the face: later searches spiral
            self._stop()
        elif strain_px > self.config.contact_px:  # touching: back to the centre, and done
            self._path_s = 0.0
            self._stop()
            self._disabled = True
        else:
            if face_missing and self.config.hold_s > 0.0:
                self._hold_until_s = t_s + self.config.hold_s
                self._hold_longest_s = t_s + max(self.config.hold_s, self.config.max_hold_s)
                self._felt_in_hold = False
                self._face_y_m = None  # held once: a strain felt again re-arms the hold
                self.holds += 1
            self._felt_in_hold = self._felt_in_hold or strain_px > 0.0
            if self._hold_until_s is None or not self._holding(t_s):
                self._hold_until_s = None
                self._path_s += t_s - self._t_prev_s
            self._t_prev_s = t_s
        return self._along_path()

    def _holding(self, t_s: float) -> bool:
        """Whether the hold goes on at ``t_s``: until hold_s, then while nothing is felt up to
        max_hold_s (over the opening the tip meets no face, and the ESC alone engages it at
        0.1-0.15 mm/s: 2 s gained it 0.28 mm of the 0.3 mm that ends the search)."""
        if t_s < self._hold_until_s:
            return True
        return not self._felt_in_hold and t_s < self._hold_longest_s

    def _face_missing(self, strain_px: float, tip_y_m: float, estimate_y_m: float) -> bool:
        """Whether this frame finds no face where one was last felt; tracks the face's depth.

        A face is a strain felt with the tip at or past the estimate, the insertion dither's
        centre: pressed. Drawn back from a face, the gel shows a strain too (3-4 px at the
        dither's top, the tip 0.3 mm shallower than its centre: L2 from a vision start).
        Taken for a face, it made the next frames "deeper than the face", and the path held
        at every dither period: 1.1 deg into its twist sweep after 260 s."""
        if not math.isfinite(tip_y_m):
            return False
        if strain_px > 0.0 and tip_y_m < estimate_y_m:  # felt drawn back: no face
            self._pressing = False
            return False
        if strain_px > 0.0:  # on the face: its depth is the deepest the tip got this time
            pressing = self._pressing and self._face_y_m is not None
            self._face_y_m = max(self._face_y_m, tip_y_m) if pressing else tip_y_m
            self._pressing = True
            return False
        self._pressing = False
        return self._face_y_m is not None and tip_y_m > self._face_y_m + self.config.face_margin_m

    def estimate_bounds(self, offset: NDArray) -> tuple[NDArray, NDArray]:
        """(lower, upper) (6,) for the ESC's estimate, so that the estimate plus ``offset``
        stays within ``max_travel_m`` of the start in x and z; the other axes are free."""
        lower, upper = np.full(6, -np.inf), np.full(6, np.inf)
        lateral = [_X, _Z]
        lower[lateral] = -self.config.max_travel_m - offset[lateral]
        upper[lateral] = self.config.max_travel_m - offset[lateral]
        return lower, upper

    def _stop(self) -> None:
        self._t_prev_s = None
        self._hold_until_s = None
        self._history.clear()

    def _watch(self, t_s: float, y_m: float) -> None:
        history = self._history
        history.append((t_s, y_m))
        window_s = self.config.stall_window_s
        while t_s - history[0][0] > window_s:
            history.popleft()
        if t_s - history[0][0] < 0.95 * window_s:
            return  # not yet a full window
        ys = [y for _, y in history]
        if max(ys) - ys[0] < self.config.progress_m:
            self._t_prev_s = t_s
            self._stall_y_m = max(ys)
            self.searches += 1

    def _keeps_contact(self) -> bool:
        """Whether a strain met now keeps the offset: on the spiral, with keep_spiral_contact."""
        elapsed_s, sweep_s = self._phase_s()
        return self.config.keep_spiral_contact and elapsed_s >= sweep_s

    def _phase_s(self) -> tuple[float, float]:
        """(time into the path's present cycle, the twist sweep's length in it)."""
        c = self.config
        sweep_s = 0.0 if self._sweep_dropped else 4.0 * c.twist_range_rad / c.twist_speed_rad_s
        spiral_s = 2.0 * c.max_radius_m**2 / (2.0 * c.pitch_m / (2.0 * math.pi)) / c.speed_m_s
        return math.fmod(self._path_s, sweep_s + spiral_s), sweep_s

    def _along_path(self) -> NDArray:
        """The centre plus the path at its clock: a twist sweep, then a spiral, repeated."""
        c = self.config
        elapsed_s, sweep_s = self._phase_s()
        offset = self._centre.copy()
        if elapsed_s < sweep_s:
            offset[_TWIST] += twist_offset_rad(elapsed_s, c.twist_range_rad, c.twist_speed_rad_s)
        else:
            arc_m = c.speed_m_s * (elapsed_s - sweep_s)
            dx, dz = spiral_offset_m(arc_m, c.pitch_m, c.max_radius_m)
            offset[_X] += dx
            offset[_Z] += dz
        return offset
