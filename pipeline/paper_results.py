"""The paper's published results as data, to print beside ours (``estac-experiment``).

Transcribed from the paper (arXiv 2410.02595; its LaTeX tables ``table:merged_results``,
``table:accuracyrandom``, ``tab:insertion_success_vision``) and the summary numbers in the
text (docs/experiments.md, "The paper's published figures"). All of it is the real robot's.

Axes are the paper's and the task frame's: ``x`` and ``z`` lateral (mm), ``y`` the insertion
axis, ``rx``/``ry``/``rz`` rotations about them (deg); the same names ``InitSpec.parse`` takes.
A cell of a table is keyed by ``(axis, value)`` (one-axis) or ``(axis, (low, high))`` (random
6-DoF marginals); ``None`` is the paper's "-" (no successful trial, so no insertion time).
"""

from __future__ import annotations

from collections.abc import Sequence

Cell = float | None

TRANSLATIONS_MM = (-2.5, -1.9, 1.9, 2.5)
ROTATIONS_DEG = (-10.0, -5.0, 5.0, 10.0)
CMA_ROTATIONS_DEG = (-5.0, -2.0, 2.0, 5.0)

# Column order of table:merged_results: ESC (20 columns), then CMA-ES (8 columns).
ONE_AXIS_COLUMNS: tuple[tuple[str, float], ...] = (
    *((axis, v) for axis in ("x", "z") for v in TRANSLATIONS_MM),
    *((axis, v) for axis in ("rx", "ry", "rz") for v in ROTATIONS_DEG),
)
CMA_COLUMNS: tuple[tuple[str, float], ...] = tuple(
    (axis, v) for axis in ("rx", "rz") for v in CMA_ROTATIONS_DEG
)
ONE_AXIS_TRIALS_PER_CELL = 3

_ = None  # the paper's "-"
_MERGED_SUCCESS_PCT = {
    "L1": (100, 100, 100, 100, 100, 100, 100, 0, 100, 100, 100, 100, 100, 100, 100, 33,
           100, 100, 100, 100, 0, 100, 67, 0, 0, 33, 0, 0),
    "L2": (67, 67, 100, 0, 33, 100, 33, 67, 100, 100, 100, 67, 100, 100, 100, 100,
           67, 100, 67, 67, 0, 0, 33, 0, 0, 0, 33, 0),
    "L3": (100, 100, 100, 0, 0, 100, 100, 0, 100, 67, 100, 100, 0, 100, 33, 0,
           100, 33, 67, 100, 33, 100, 100, 67, 100, 67, 67, 67),
    "L4": (100, 100, 100, 100, 100, 100, 100, 100, 100, 100, 100, 67, 100, 100, 100, 100,
           100, 100, 100, 100, 67, 100, 100, 33, 67, 0, 100, 0),
}
_MERGED_TIME_S = {
    "L1": (322, 96, 93, 117, 215, 106, 93, _, 232, 116, 113, 217, 505, 91, 85, 120,
           160, 123, 136, 181, _, 249, 265, _, _, 231, _, _),
    "L2": (335, 195, 164, _, 256, 196, 739, 338, 188, 153, 153, 185, 201, 308, 147, 203,
           300, 164, 170, 490, _, _, 213, _, _, _, 267, _),
    "L3": (335, 89, 83, _, _, 118, 53, _, 145, 36, 80, 155, _, 44, 62, _,
           85, 41, 52, 106, 73, 48, 65, 56, 61, 55, 47, 112),
    "L4": (86, 90, 97, 88, 104, 95, 106, 86, 100, 100, 104, 99, 111, 91, 90, 68,
           115, 113, 108, 96, 142, 162, 208, 185, 220, _, 194, _),
}


def _split(rows: dict[str, Sequence[Cell]]) -> tuple[dict, dict]:
    """Rows of 28 cells -> (ESC table, CMA-ES table), each ``lock -> (axis, value) -> cell``."""
    esc = {lock: dict(zip(ONE_AXIS_COLUMNS, row[:20], strict=True)) for lock, row in rows.items()}
    cma = {lock: dict(zip(CMA_COLUMNS, row[20:], strict=True)) for lock, row in rows.items()}
    return esc, cma


ONE_AXIS_SUCCESS_PCT, CMA_SUCCESS_PCT = _split(_MERGED_SUCCESS_PCT)
ONE_AXIS_TIME_S, CMA_TIME_S = _split(_MERGED_TIME_S)

# table:accuracyrandom: marginal distributions over 30 random starts per lock.
TRANSLATION_BINS_MM = ((-2.5, -1.9), (-1.9, 0.0), (0.0, 1.9), (1.9, 2.5))
ROTATION_BINS_DEG = ((-10.0, -5.0), (-5.0, 0.0), (0.0, 5.0), (5.0, 10.0))
RANDOM_COLUMNS: tuple[tuple[str, tuple[float, float]], ...] = (
    *((axis, b) for axis in ("x", "z") for b in TRANSLATION_BINS_MM),
    *((axis, b) for axis in ("rx", "ry", "rz") for b in ROTATION_BINS_DEG),
)
RANDOM_TRIALS_PER_LOCK = 30
RANDOM_TRIALS_PER_BIN = dict(zip(RANDOM_COLUMNS, (
    2, 9, 15, 4, 2, 10, 13, 5, 8, 8, 9, 5, 6, 6, 11, 7, 10, 7, 6, 7), strict=True))
_RANDOM_SUCCESS_PCT = {
    "L1": (100, 67, 73, 100, 0, 90, 85, 60, 100, 62, 78, 60, 67, 67, 91, 71, 100, 100, 67, 29),
    "L2": (50, 67, 80, 0, 100, 80, 54, 40, 62, 62, 78, 40, 67, 67, 64, 57, 70, 43, 67, 71),
    "L3": (50, 56, 47, 0, 0, 50, 46, 40, 62, 12, 33, 80, 33, 67, 36, 43, 70, 14, 67, 14),
    "L4": (100,) * 20,
}
_RANDOM_TIME_S = {
    "L1": (125, 277, 204, 169, _, 226, 177, 285, 205, 261, 173, 225, 173, 161, 270, 449,
           151, 161, 167, 383),
    "L2": (1360, 387, 429, _, 545, 416, 385, 860, 389, 430, 594, 289, 303, 571, 507, 594,
           346, 556, 410, 587),
    "L3": (210, 301, 406, _, _, 325, 341, 445, 277, 342, 403, 406, 406, 250, 324, 170,
           487, 320, 262, 419),
    "L4": (135, 130, 138, 125, 132, 107, 139, 173, 114, 109, 123, 223, 165, 103, 150, 106,
           106, 146, 129, 153),
}
RANDOM_SUCCESS_PCT = {
    lock: dict(zip(RANDOM_COLUMNS, row, strict=True)) for lock, row in _RANDOM_SUCCESS_PCT.items()
}
RANDOM_TIME_S = {
    lock: dict(zip(RANDOM_COLUMNS, row, strict=True)) for lock, row in _RANDOM_TIME_S.items()
}

# tab:insertion_success_vision: success % of 10 vision-initialised trials per object.
VISION_LOCKS = ("L1", "L2", "L3", "L4")
VISION_ASSEMBLIES = ("00340", "00320", "00346", "00015", "00296")
VISION_TRIALS_PER_OBJECT = 10
VISION_OURS_PCT = {
    "L1": 80, "L2": 80, "L3": 50, "L4": 90,
    "00340": 100, "00320": 100, "00346": 100, "00015": 100, "00296": 90,
}
VISION_OURS_NC_PCT = {"00340": 30, "00320": 80, "00346": 40, "00015": 60, "00296": 40}
VISION_AUTOMATE_PCT = {"00340": 80, "00320": 80, "00346": 80, "00015": 100, "00296": 90}

# Summary numbers from the text: (success %, mean insertion time of successes in s or None,
# number of trials).
SUMMARY: dict[str, tuple[float, float | None, int]] = {
    "one-axis": (83.8, 147.0, 240),
    "one-axis small (1.9 mm, 5 deg)": (90.8, 122.0, 120),
    "one-axis large (2.5 mm, 10 deg)": (76.7, 171.0, 120),
    "one-axis L1": (93.0, 169.0, 60),
    "one-axis L2": (77.0, 232.0, 60),
    "one-axis L3": (65.0, 105.0, 60),
    "one-axis L4": (98.0, 98.0, 60),
    "random-6dof": (71.0, 262.0, 120),
    "random-6dof L1": (77.0, 210.0, 30),
    "random-6dof L2": (63.0, 465.0, 30),
    "random-6dof L3": (44.0, 351.0, 30),
    "random-6dof L4": (100.0, 134.0, 30),
    "vision locks": (75.0, None, 40),
    "vision assemblies chamfered (Ours)": (98.0, None, 50),
    "vision assemblies not chamfered (Ours-NC)": (50.0, None, 50),
    "vision assemblies AutoMate generalist": (86.0, None, 50),
    "vision assemblies AutoMate specialist": (90.0, None, 50),
    "cma": (42.0, None, 96),
    "cma random poses": (10.0, None, 20),  # 2 of 20
}
