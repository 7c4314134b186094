"""Contact-adaptive advance for the ESC (``esc-adaptive``): an extension beyond the paper.

The paper's ESC advances only as fast as its gradient estimate allows: with its gains, about
0.14 mm/s when nothing touches, so a 15 mm keyway takes over 100 s even when aligned. The
objective's slope along the insertion axis is known there (L_insertion falls 1 m per metre
of advance, and the strain reads 0), so nothing needs estimating: ``ContactAdaptation``
moves the ESC's estimate of the insertion axis forward at ``free_feed_m_s`` while

- the strain reads 0 (below the tracker's dead band): nothing is felt;
- the estimate is at most ``max_lead_m`` ahead of the measured tip: nothing blocks the tip
  unseen (a press the gel does not show yet is taken up by the fingers first);
- the estimate is short of full depth;
- no strain has been felt since the tip was last ``resume_m`` shallower than now.

A felt strain stops the feed, and the ESC's own gradient step alone acts, as the paper's
(with esc-search's spiral on a stall). The feed resumes only once the tip has gone
``resume_m`` deeper than where the strain was felt: past the pin or edge it met. Resumed at
once, it pressed the tip back onto a flat face each time the strain fell below the dead band;
the strain then rose over the search's contact level and ended the search for good (L3,
started 2.5 mm off: a timeout, where esc-search inserts). The ESC's dither and filters are the
paper's and run throughout.

Once the tip is in the opening, the walls it rubs show a strain of a few pixels at nearly
every frame, so the rule above stopped the feed for the whole keyway: the ESC alone then went
on at its 0.1-0.15 mm/s (L4, 2 mm off: 135 s for the last 16 mm, of 200 s). The tip is taken
to be *engaged* once it is ``engaged_m`` (2 mm) deeper than where it first felt a strain: past
the face, its slope and the chamfer. Engaged, the feed goes on at ``engaged_feed_m_s``
(0.5 mm/s) while the strain stays below ``engaged_feed_px`` (twice the dead band, the
search's contact level), the lead bound still holding: a pin or a wedge that stops the tip
stops the feed within ``max_lead_m``. At the free feed's 1 mm/s the strain rose from under
6 px to 15 px within a frame or two on a tilted key (a strain abort on 40 random starts).

A wedged key (the paper's L1 failures: held by an edge, strain high, no way forward) is
detected as a strain of at least ``wedged_px`` while the measured tip gains less than
``wedge_progress_m`` along the axis over ``wedge_window_s``. The estimate then backs off
``back_off_m`` along the axis at ``back_off_speed_m_s`` (the ESC keeps wiggling, from a
place where the edge no longer holds the tip), at most ``max_back_offs`` times a run.
A strain of ``retreat_px`` or more backs off the same way whatever the progress, and faster
(``retreat_speed_m_s``): a key turned in its keyway is driven deeper by the ESC's advance
while the strain climbs to the abort (L4 started at rz = -10 deg: 6 to 15 px over 25 s, each
frame a little deeper), and the insertion dither's upstroke can press a tip onto a sharp
edge (00340 not chamfered: 11.7, 14.0, 15.4 px in three frames).

In contact the paper's rotation gains set the pace: a key tilted 10 deg on its keyway turns
back at about 0.065 deg/s (L4, rx = -10 deg: 150 s of its 212). ``rotation_gain_scale``
multiplies the ESC's rotation gains (``adaptive_esc``); with nothing felt the objective has
no slope in rotation, so the larger gains act only in contact. At 6x a tilted key comes
back about 20% sooner than at 3x; at 10x the strain overshot to an abort (docs/decisions.md).
The lateral gains stay the paper's. Larger, the ESC followed a face that slopes toward the
opening (L1, L4) down into it sooner, but it followed L2's raised keyhole away from the
opening as fast (at 3x, keys twisted on it slid off before the twist sweep began), and in the
tests' fake hole 2x drove the tip into the walls to the strain abort (docs/decisions.md).

On a stall it searches as esc-search does (``estac.control.search``), with ``SEARCH``: the
stall is judged over 10 s, not 20 (with the feed, a tip that is free gains 10 mm in that
time), and the path holds where the tip found no face, which lets it move faster: the
spiral at 0.5 mm/s, the twist sweep at 2 deg/s. A hold in which nothing is felt goes on up to
5 s (``max_hold_s``): the tip is over the opening, and the ESC alone needs about 2-3 s there to
gain the 0.3 mm that ends the search. The spiral's turns lie 1 mm apart, not 0.5: L1's 2.0 mm
blade meets its 2.3 mm keyway's bevel from up to 1.35 mm across it (0.15 mm of clearance
and the two 0.6 mm bevels), so a spiral of half the length still passes within reach. Together
they halve the search's path; either alone bought nothing on the lateral starts
(docs/decisions.md, "The search's path halved"). A strain met on the spiral keeps the offset
it reached (``keep_spiral_contact``): there the tip has found the opening's edge, and going
back to the centre threw the find away (L4, 2.5 mm off: a timeout, 250 s with it). Until
the tip has engaged, a strain met in the twist sweep is the face's too (``engaged`` goes to
the search as its ``entered``): later searches leave the sweep out instead of ending.

Where full depth lies is known only as well as the start: a vision start may be placed
millimetres short of the opening or inside it (a real cell's errors: 7 mm short and 5 mm deep
on the twin's vision presets). The paper's test counts the travel from the start, so it
claimed keys 1-7 mm short and pressed seated plugs to the timeout. ``InsertionConfig``'s
``depth_uncertainty_m`` (u) says how far off the start may be; esc-adaptive then feeds up to
d + u and succeeds when the tip is *seated*: entered (``engaged_m`` deeper within
``entered_within_s`` under strains below ``seated_px`` since the first touch, or deeper than
any face could be), at least d - u
in, pressed (a strain felt within ``seated_pressed_s``) and no ``seated_progress_m`` deeper
for ``seated_window_s`` (``SeatTest``). A tip stopped on a face has not entered, so it does
not read as seated.
With u = 0 (starts placed on the true opening) the paper's test ends the run first.

Pure: no clock, no I/O; time, strain, the estimate and the measured tip are arguments.
The safety envelope judges every command as before (``estac.control.safety``).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from estac.control.esc import EscConfig
from estac.control.search import SearchConfig

_Y = 1
_ROTATIONS = slice(3, 6)


# esc-adaptive's search on a stall: faster than esc-search's, for it holds where no face is felt
SEARCH = SearchConfig(stall_window_s=10.0, speed_m_s=0.0005, pitch_m=0.001,
                      twist_speed_rad_s=math.radians(2.0), hold_s=2.0, max_hold_s=5.0,
                      keep_spiral_contact=True)


@dataclass(frozen=True)
class AdaptiveConfig:
    """The feed and the wedge back-off; metres, seconds, tracker pixels; task frame."""

    free_feed_m_s: float = 0.001  # advance while nothing is felt: 7x the paper's ESC
    max_lead_m: float = 0.001  # ... and the estimate is at most this ahead of the measured
    # tip: the insertion dither's amplitude (0.5 mm) and as much again
    resume_m: float = 0.001  # after a felt strain, the feed waits for the tip this much deeper
    wedged_px: float = 8.0  # a strain this high ...
    wedge_window_s: float = 8.0  # ... for this long ...
    wedge_progress_m: float = 0.0002  # ... with the tip gaining less than this is a wedge
    back_off_m: float = 0.001  # then the estimate retreats this far along the axis ...
    back_off_speed_m_s: float = 0.001  # ... at this speed
    max_back_offs: int = 4  # per run
    retreat_px: float = 10.0  # a strain this high backs off at once, two thirds of the 15 px
    # abort: from 12 px, an edge took the strain to 15 px within three frames
    retreat_speed_m_s: float = 0.005  # ... at this speed, the envelope's after an abort (at
    # 1 mm/s a frame gave back 0.07 mm)
    rotation_gain_scale: float = 6.0  # the ESC's rotation gains, times the paper's
    engaged_m: float = 0.002  # engaged: the tip this far past where it first felt a strain ...
    engaged_feed_px: float = 6.0  # ... where the feed goes on under strains below this ...
    engaged_feed_m_s: float = 0.0005  # ... at this speed (at 1 mm/s strains neared the abort)
    seated_window_s: float = 5.0  # seated: entered, no deeper for this long (3.5 periods of
    # the insertion dither) ...
    seated_progress_m: float = 0.0002  # ... by this much ...
    seated_pressed_s: float = 1.5  # ... pressed within this long (a dither period) ...
    seated_px: float = 6.0  # ... and entered under strains below this ...
    entered_within_s: float = 20.0  # ... within this long: 2 mm at the ESC alone's 0.1 mm/s

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"AdaptiveConfig.{item.name} must be finite and > 0, "
                                 f"got {value}")
        if self.max_back_offs != int(self.max_back_offs):
            raise ValueError("AdaptiveConfig.max_back_offs must be a whole number")


def adaptive_esc(esc: EscConfig, config: AdaptiveConfig) -> EscConfig:
    """``esc`` with its rotation gains (alpha, beta, gamma) times ``rotation_gain_scale``."""
    gain = np.array(esc.gain, dtype=float)
    gain[_ROTATIONS] *= config.rotation_gain_scale
    return dataclasses.replace(esc, gain=tuple(float(k) for k in gain))


class ContactAdaptation:
    """Feed the estimate it while free, back it off when wedged: ``shift`` returns what to add
    to the ESC's estimate (6,) at each iteration."""

    def __init__(self, config: AdaptiveConfig, depth_m: float) -> None:
        self.config = config
        self._depth_m = depth_m
        self._t_prev_s: float | None = None
        self._pressed: deque[tuple[float, float]] = deque()  # (t_s, measured y) while pressed
        self._retreat_left_m = 0.0
        self._retreat_speed_m_s = config.back_off_speed_m_s
        self._felt_at_y_m: float | None = None  # where a strain was last felt, until passed
        self._first_felt_y_m: float | None = None  # where a strain was first felt
        self._engaged = False  # the tip engaged_m past that, at the last frame
        self.back_offs = 0
        self.retreats = 0  # back-offs for a strain of retreat_px or more

    @property
    def backing_off(self) -> bool:
        return self._retreat_left_m > 0.0

    @property
    def engaged(self) -> bool:
        """The tip ``engaged_m`` past where it first felt a strain, at the last frame."""
        return self._engaged

    def shift(self, t_s: float, strain_px: float, theta_hat: NDArray,
              theta_measured: NDArray) -> NDArray:
        """The change to the estimate for this iteration (only its insertion axis moves).
        ``strain_px`` as the tracker reports it (0 within the dead band); times must not
        decrease; a NaN measured tip feeds nothing."""
        dt_s = 0.0 if self._t_prev_s is None else t_s - self._t_prev_s
        if dt_s < 0.0:
            raise ValueError(f"t_s must not decrease: {t_s} after {self._t_prev_s}")
        self._t_prev_s = t_s
        delta = np.zeros(6)
        y_hat_m, y_m = float(theta_hat[_Y]), float(theta_measured[_Y])
        c = self.config
        if strain_px > 0.0 and math.isfinite(y_m) and self._first_felt_y_m is None:
            self._first_felt_y_m = y_m
        first = self._first_felt_y_m
        self._engaged = first is not None and math.isfinite(y_m) and y_m >= first + c.engaged_m
        if strain_px > 0.0 and math.isfinite(y_m):
            felt = self._felt_at_y_m
            self._felt_at_y_m = y_m if felt is None else max(felt, y_m)
        elif self._felt_at_y_m is not None and y_m > self._felt_at_y_m + c.resume_m:
            self._felt_at_y_m = None  # past what it met
        if self.backing_off:
            step_m = min(self._retreat_left_m, self._retreat_speed_m_s * dt_s)
            self._retreat_left_m -= step_m
            delta[_Y] = -step_m
        elif strain_px >= c.retreat_px:
            self.retreats += 1
            self._back_off(c.retreat_speed_m_s)
        elif self._wedged(t_s, strain_px, y_m):
            self.back_offs += 1
            self._back_off(c.back_off_speed_m_s)
        elif y_hat_m - y_m <= c.max_lead_m and y_hat_m < self._depth_m:
            delta[_Y] = min(self._feed_m_s(strain_px) * dt_s, self._depth_m - y_hat_m)
        return delta

    def _back_off(self, speed_m_s: float) -> None:
        self._retreat_left_m, self._retreat_speed_m_s = self.config.back_off_m, speed_m_s
        self._pressed.clear()

    def _feed_m_s(self, strain_px: float) -> float:
        """The feed's speed: free while nothing is felt, and once engaged under light strain."""
        c = self.config
        if self._felt_at_y_m is None:
            return c.free_feed_m_s
        return c.engaged_feed_m_s if self._engaged and strain_px < c.engaged_feed_px else 0.0

    def _wedged(self, t_s: float, strain_px: float, y_m: float) -> bool:
        c = self.config
        if strain_px < c.wedged_px or not math.isfinite(y_m) or self.back_offs >= c.max_back_offs:
            self._pressed.clear()
            return False
        pressed = self._pressed
        pressed.append((t_s, y_m))
        while t_s - pressed[0][0] > c.wedge_window_s:
            pressed.popleft()
        if t_s - pressed[0][0] < 0.95 * c.wedge_window_s:
            return False  # not pressed for a full window yet
        ys = [y for _, y in pressed]
        return max(ys) - ys[0] < c.wedge_progress_m


class SeatTest:
    """Seated: entered, at least ``seat_from_m`` in, pressed and no longer going deeper.

    - Entered: since the strain was first felt, the measured tip went ``engaged_m`` deeper than
      it had ever been within ``entered_within_s``, in frames whose strain stayed under
      ``seated_px``. Pressed on a face, the fingers and the gel let the TCP on by a millimetre
      or two, but mostly as the strain climbs (00296, not chamfered: 2 mm on with 14 px, the
      tip 0.7 mm in); in a hole the tip slides in under the light strain of its walls. Counted
      over the whole run, a tip hovering on 00296's face crept 2.3 mm deeper in 215 s of
      light frames (never more than 1.0 mm in 20 s; the TCP 2.5 mm on, the tip 0.5 mm in)
      and read as seated; in the same socket a tip that entered gained 4 mm in 20 s. A
      start placed inside the opening can slide to the bottom without a touch (00320: first
      felt at the bottom, 1.9 mm deeper than counted), so a tip ``engaged_m`` deeper than the
      start's whole uncertainty has entered too: the face lies at most ``uncertainty_m`` in.
    - Pressed: a strain felt (over the dead band) within the last ``seated_pressed_s``; at
      the bottom the ESC presses only at the bottom of its insertion dither, 3-4 px.
    - No longer deeper: the tip has not gone ``seated_progress_m`` past its deepest for
      ``seated_window_s``, which the insertion dither's +-0.5 mm does not fool (it is measured
      against the deepest, not the last, frame). A back-off (``backing_off``: a wedge or a
      strain near the abort) starts the window again: a tip backed off is being worked past
      what holds it, not seated. Without that, a key jammed 5.5 mm into 00296's unchamfered
      socket (of 7.3; the judge counts 5.8) read as seated while a retreat drew it back.

    Pure: time, strain, the measured tip's y and the back-off are arguments."""

    def __init__(self, config: AdaptiveConfig, seat_from_m: float, uncertainty_m: float,
                 ) -> None:
        self.config = config
        self._seat_from_m = seat_from_m
        self._past_any_face_m = uncertainty_m + config.engaged_m
        self._deepest_m = -math.inf  # the deepest measured tip so far
        self._deepest_t_s = -math.inf  # when it last went seated_progress_m deeper
        self._stalled_from_m = -math.inf  # ... and how deep it was then
        self._gains: deque[tuple[float, float]] = deque()  # (t_s, m) on the deepest, light
        self._entered = False
        self._felt = False
        self._pressed_t_s = -math.inf  # when a strain was last felt

    def seated(self, t_s: float, strain_px: float, y_m: float, backing_off: bool = False,
               ) -> bool:
        c = self.config
        if not math.isfinite(y_m):
            return False
        if y_m > self._deepest_m:
            if self._felt and strain_px < c.seated_px:
                self._gain(t_s, y_m - self._deepest_m)
            self._deepest_m = y_m
        if y_m > self._stalled_from_m + c.seated_progress_m or backing_off:
            self._stalled_from_m, self._deepest_t_s = max(y_m, self._stalled_from_m), t_s
        if strain_px > 0.0:
            self._felt, self._pressed_t_s = True, t_s
        self._entered = self._entered or self._deepest_m >= self._past_any_face_m
        return (self._entered and self._deepest_m >= self._seat_from_m
                and t_s - self._deepest_t_s >= c.seated_window_s
                and t_s - self._pressed_t_s <= c.seated_pressed_s)

    def _gain(self, t_s: float, gain_m: float) -> None:
        gains = self._gains
        gains.append((t_s, gain_m))
        while t_s - gains[0][0] > self.config.entered_within_s:
            gains.popleft()
        self._entered = self._entered or sum(m for _, m in gains) >= self.config.engaged_m
