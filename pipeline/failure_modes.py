"""The paper's failure modes, told apart in a failed trial by its stop and the twin's judge.

The paper (its analysis of the one-axis and random 6-DoF experiments, 360 trials together)
counts: L1's key wedged on the keyway's sharp edges (12), L2's key caught at the entrance (7)
and moved over its raised keyhole (11), L3's key on its flat face (33), the strain limit
exceeded (3), and 5 failures whose reason was not recorded. Here a failure is sorted by where
the held tip ended (ground truth, for judging only, never seen by the controllers):

- ``strain abort``: the controller stopped on the strain limit, wherever the tip was;
- ``wedged``: the tip entered the hole (``ENTERED_MM`` or deeper) and stopped short of depth;
- ``caught at the entrance``: not entered, within ``AT_ENTRANCE_MM`` of the hole's axis;
- ``off the hole``: not entered and farther off: on the face beside the opening (L3's flat
  face, over L2's raised keyhole rim);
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
AT_ENTRANCE_MM = 1.5  # the keyways are 2.3 mm and more across: 1.5 mm off is still at the mouth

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
    if true_depth_mm >= ENTERED_MM:
        return WEDGED
    return AT_ENTRANCE if true_lateral_mm <= AT_ENTRANCE_MM else OFF_THE_HOLE
