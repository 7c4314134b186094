"""Open3D calls that repeat exactly: its random generator seeded, and one thread.

Open3D (0.20 on) runs its parallel loops on oneTBB, which ignores ``OMP_NUM_THREADS`` and
splits work by scheduling: RANSAC's iterations draw from one shared generator in whatever
order the threads reach it, and ICP adds up its per-thread sums in the order they finish. With
more than one thread the same depth image gives a table plane or a pose that differs in the
last bits on an idle machine and by micrometres on a loaded one (measured on the L3 vision
frame), and a seeded trial does not repeat. One thread makes a camera stage about 0.1 s
slower on two cores (0.24 -> 0.32 s for an L3 pose).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import open3d as o3d


@contextmanager
def seeded_open3d(seed: int) -> Iterator[None]:
    """Inside: Open3D's random generator reseeded with ``seed`` and Open3D on one thread;
    the previous thread limit is restored on leaving."""
    previous_threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    o3d.utility.random.seed(seed)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(previous_threads)
