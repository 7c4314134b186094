"""What every ``estac-*`` entry point shares: logging set-up and one-line error reporting.

Library code raises; entry points catch. A user never sees a traceback for bad input or a
missing device: they get ``estac-<tool>: error: <message>`` on stderr and exit code 2
(``--debug`` shows the traceback).

A SIGTERM ends a tool as Ctrl-C does: raised in the main thread, it unwinds every ``finally``
(the arm stopped, an experiment's workers killed) and the tool exits 143. Python's default
for SIGTERM ends the process at once, with no ``finally`` run: an arm left servoing until
the controller's own timeout, and spawned workers running on without a parent.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from estac.models.catalogue import InsertionObject
    from estac.perception.segmentation import SegmenterOptions

log = logging.getLogger(__name__)

EXIT_USER_ERROR = 2
MAX_SEED = 2**32 - 1  # seeds are 32-bit unsigned, as numpy's legacy seeding takes them

# Exceptions that mean "bad input or a device problem", reported in one line. Anything else
# is a bug in estac and keeps its traceback.
USER_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,
    LookupError,
    OSError,
    RuntimeError,
    TimeoutError,
)


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags every tool understands."""
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress at INFO")
    parser.add_argument("--debug", action="store_true", help="log at DEBUG, show tracebacks")


def tool_parser(prog: str, doc: str | None) -> argparse.ArgumentParser:
    """An entry point's parser: its module docstring's first line as the description, the
    rest (examples, exit status) as the epilog, and the flags every tool understands."""
    text = doc or ""
    parser = argparse.ArgumentParser(
        prog=prog, description=text.split("\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=text.split("\n", 2)[-1],
    )
    add_common_arguments(parser)
    return parser


def add_object_arguments(parser: argparse.ArgumentParser) -> None:
    """Which object: a catalogue id (with the AutoMate folder and chamfer) or a user's YAML."""
    from estac.models.catalogue import PAPER_CHAMFER_MM

    parser.add_argument("--object", default="00015", help="catalogue id (default: 00015)")
    parser.add_argument("--object-file", type=Path, help="a user object (YAML) to insert")
    parser.add_argument("--assets", type=Path, help="folder of the AutoMate meshes")
    parser.add_argument(
        "--chamfer-mm", type=float,
        help=f"chamfer on the opening and the tip (default: {PAPER_CHAMFER_MM} for AutoMate, "
        "as designed for locks; 0: as released)",
    )


def object_from_args(args: argparse.Namespace) -> InsertionObject:
    """The object ``add_object_arguments``' flags name; ValueError names the bad flag."""
    from estac.models.catalogue import (
        LOCK_IDS,
        PAPER_CHAMFER_MM,
        ChamferError,
        get_object,
        load_object_file,
    )

    if args.object_file is not None:
        if args.chamfer_mm is not None:
            raise ValueError(f"--chamfer-mm does not apply to --object-file: set chamfer_mm in "
                             f"{args.object_file}")
        return load_object_file(args.object_file)
    chamfer_mm = args.chamfer_mm
    if chamfer_mm is None and args.object not in LOCK_IDS:
        chamfer_mm = PAPER_CHAMFER_MM
    try:
        return get_object(args.object, assets_dir=args.assets, chamfer_mm=chamfer_mm)
    except ChamferError as exc:
        raise ValueError(f"--chamfer-mm {exc.detail}") from exc


def add_perception_arguments(parser: argparse.ArgumentParser) -> None:
    """The camera stage's registered names: pose estimator and segmenter (with SAM2's files);
    the registries refuse an unknown name in one line that lists the valid ones."""
    from estac.perception.pose import ESTIMATORS
    from estac.perception.segmentation import SEGMENTERS

    parser.add_argument("--estimator", default="icp", metavar="NAME",
                        help=f"pose estimator: {', '.join(ESTIMATORS)} (default: icp)")
    parser.add_argument("--segmenter", default="depth", metavar="NAME",
                        help=f"target segmenter: {', '.join(SEGMENTERS)} (default: depth; sam2 "
                        "needs the two flags below)")
    parser.add_argument("--sam2-checkpoint", type=Path, metavar="PATH",
                        help="SAM2 checkpoint (.pt) for --segmenter sam2")
    parser.add_argument("--sam2-config", metavar="NAME",
                        help="SAM2 model config name, e.g. configs/sam2.1/sam2.1_hiera_s.yaml")


def segmenter_options(args: argparse.Namespace) -> SegmenterOptions:
    """The ``SegmenterOptions`` of ``add_perception_arguments``' flags."""
    from estac.perception.segmentation import SegmenterOptions

    return SegmenterOptions(sam2_checkpoint=args.sam2_checkpoint, sam2_config=args.sam2_config)


def check_seed(seed: int) -> None:
    """``--seed`` as every tool takes it: 0 to ``MAX_SEED``."""
    if not 0 <= seed <= MAX_SEED:
        raise ValueError(f"--seed must be in 0..{MAX_SEED}, got {seed}")


def check_output_path(option: str, path: Path, suffix: str | None = None) -> None:
    """Refuse, before any work, an output file ``option`` could not write: a directory, a
    name without ``suffix`` (matplotlib would append its own), a place under a regular file or
    in a folder without write permission. Folders still missing are made when it is written."""
    if path.is_dir():
        raise ValueError(f"{option} {path} is a directory; name a file in it")
    if suffix is not None and path.suffix.lower() != suffix:
        raise ValueError(f"{option} {path} must end in {suffix}")
    folder = path.parent
    while not folder.exists():  # Path("x").parent is Path("."): this ends
        folder = folder.parent
    if not folder.is_dir():
        raise ValueError(f"{option} {path} cannot be written: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ValueError(f"{option} {path} cannot be written: no permission")


def package_versions() -> dict[str, str]:
    """The versions of the packages whose code computes a trial's numbers (recorded with it)."""
    from importlib.metadata import PackageNotFoundError, version

    found = {}
    for name in ("estac", "mujoco", "numpy", "open3d", "opencv-python-headless", "scipy"):
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = "unknown"
    return found


def configure_logging(args: argparse.Namespace) -> None:
    """Our log at the asked level; OpenCV's own log (``[ WARN:0@2.8] global cap.cpp ...``,
    printed from C++) silenced unless ``--debug``: our errors say what went wrong."""
    import cv2

    level = logging.DEBUG if args.debug else logging.INFO if args.verbose else logging.WARNING
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_INFO if args.debug
                                  else cv2.utils.logging.LOG_LEVEL_SILENT)


class Terminated(BaseException):
    """SIGTERM, as an exception: a BaseException, so no ``except Exception`` swallows it."""


def _raise_terminated(_signum: int, _frame: object) -> None:
    raise Terminated


def run_tool(
    prog: str,
    parser: argparse.ArgumentParser,
    body: Callable[[argparse.Namespace], int],
    argv: Sequence[str] | None = None,
) -> int:
    """Parse ``argv``, run ``body(args)`` and turn user errors into one line and exit code 2;
    Ctrl-C exits 130 and SIGTERM 143, each after every ``finally`` has run."""
    args = parser.parse_args(argv)
    configure_logging(args)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_terminated) if in_main_thread else None
    try:
        return body(args)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print(f"{prog}: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except USER_ERRORS as exc:
        if args.debug:
            raise
        message = str(exc) or type(exc).__name__
        print(f"{prog}: error: {message}", file=sys.stderr)
        return EXIT_USER_ERROR
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
