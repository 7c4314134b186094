"""The paper's failure modes, told apart in a failed trial by its stop and the twin's judge.

The paper (its analysis of the one-axis and random 6-DoF experiments, 360 trials together)
counts: L1's key wedged on the keyway's sharp edges (12), L2's key caught at the entrance (7)
and moved over its raised keyhole (11), L3's key on its flat face (33), the strain limit
exceeded (3), and 5 failures whose reason was not recorded. Here a failure is sorted by where
the held tip ended (ground truth, for judging only, never seen by the controllers):

- ``strain abort``: the controller stopped on the strain limit, wherever the tip was;
- ``off the hole``: the tip more than ``IN_HOLE_MM`` from the hole's axis: on the face beside
  the opening (L3's flat face), or over L2's raised keyhole rim and down the face that slopes
  away from it, which can leave the tip below the mouth's plane;
- ``wedged``: on the axis, ``ENTERED_MM`` or more into the hole, short of full depth;
- ``caught at the entrance``: on the axis, not that far in;
- ``not judged``: no ground truth (a hardware row), as the paper's 5 unrecorded.
"""

from __future__ import annotations

STRAIN_ABORT = "strain abort"
WEDGED = "wedged"
AT_ENTRANCE = "caught at the entrance"
OFF_THE_HOLE = "off the hole"
NOT_JUDGED = "not judged"
MODES = (WEDGED, AT_ENTRANCE, OFF_THE_HOLE, STRAIN_ABORT, NOT_JUDGED)

ENTERED_MM = 2.0  # the keys' tips are chamfered 0.3-0.7 mm: 2 mm in is past any chamfer
IN_HOLE_MM = 1.5  # the keyways are 2.3 mm and more across: within 1.5 mm is at or in the mouth

# The paper's counts per lock and mode (experiments 1 and 2 together). Its 3 strain aborts
# come with L3's two difficulties ("these two issues"), so they are L3's.
PAPER_FAILURES = {
    "L1": {WEDGED: 12},
    "L2": {AT_ENTRANCE: 7, OFF_THE_HOLE: 11},
    "L3": {OFF_THE_HOLE: 33, STRAIN_ABORT: 3},
    "L4": {},
}
PAPER_UNRECORDED = 5


def failure_mode(stop_reason: str, true_depth_mm: float | None,
                 true_lateral_mm: float | None) -> str:
    """The mode of a failed trial (call it for failures only)."""
    if stop_reason == "strain_limit":
        return STRAIN_ABORT
    if true_depth_mm is None or true_lateral_mm is None:
        return NOT_JUDGED
    if true_lateral_mm > IN_HOLE_MM:
        return OFF_THE_HOLE
    return WEDGED if true_depth_mm >= ENTERED_MM else AT_ENTRANCE
