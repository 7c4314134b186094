"""estac-assets: fetch, list and locate the AutoMate meshes; measure a fit; export a scene.

Examples::

    estac-assets path                    # where the catalogue finds the meshes, or "none"
    estac-assets list                    # every object id, with its geometry source
    estac-assets fetch                   # download the pinned upstream commit to the user cache
    estac-assets fetch --ids 00015 00346 --mirror file:///data/automate --dest /tmp/automate
    estac-assets play 00015              # the fit's lateral play: meshes vs collision pieces
                                         # (progress on stderr, -q: none)
    estac-assets play --all --out play.csv   # every assembly present: play kept, pieces,
                                             # physics speed (resumes from play.csv)
    estac-assets scene 00015 --mjcf /tmp/00015/scene.xml   # python -m mujoco.viewer --mjcf ...

The mesh files themselves are handled by ``estac.models.assets``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path

from estac.models import catalogue
from estac.models.assets import MANIFEST_PATH, fetch, load_manifest, user_cache_dir, write_manifest
from estac.pipeline.cli import add_common_arguments, check_output_path, run_tool
from estac.pipeline.play_survey import SURVEY_SIM_SECONDS
from estac.pipeline.progress import ProgressBar, add_quiet_argument


def _body(args: argparse.Namespace) -> int:
    if args.command == "path":
        root = catalogue.find_assets_dir(args.assets)
        print(root if root else "none (paper ids use parametric stand-ins)")
    elif args.command == "list":
        for object_id in catalogue.list_objects(args.assets):
            obj = catalogue.get_object(object_id, assets_dir=args.assets)
            print(f"{object_id}\t{obj.kind}\t{obj.name}\t{obj.geometry_source}")
    elif args.command == "fetch":
        dest = Path(args.dest) if args.dest else user_cache_dir() / "automate"
        written = fetch(dest, mirror=args.mirror, ids=args.ids, manifest_path=args.manifest)
        print(f"{len(written)} file(s) fetched into {dest}")
    elif args.command == "play" and args.all:
        return print_play_survey(args)
    elif args.command == "play":
        print_fit_play(args)
    elif args.command == "scene":
        write_scene(args)
    else:  # manifest
        upstream = load_manifest(args.manifest)["upstream"]
        count = write_manifest(Path(args.source), upstream, Path(args.manifest))
        print(f"{count} files hashed into {args.manifest}")
    return 0


def _mm(value_m: float) -> str:
    return "-" if math.isnan(value_m) else f"{1e3 * value_m:.3f}"


def print_fit_play(args: argparse.Namespace) -> None:
    """``estac-assets play``: the table of ``estac.models.fit_play.measure_fit_play``, in mm."""
    from estac.models.collision import collision_geometry
    from estac.models.fit_play import measure_fit_play

    if args.samples < 100:
        raise ValueError(f"--samples must be >= 100, got {args.samples}")
    obj = _object(args)
    geometry = collision_geometry(obj)
    progress = None if args.quiet else ProgressBar()
    play = measure_fit_play(obj, geometry, samples=args.samples, progress=progress)
    print(f"{obj.object_id} ({obj.geometry_source}); pieces: {geometry.source}")
    print("lateral play, mm, meshes/pieces; rows: lift out of the assembled pose along the axis")
    print("lift mm " + "".join(f"{math.degrees(a):>12.0f}" for a in play.directions_rad))
    for lift, mesh, pieces in zip(play.lifts_m, play.mesh_m, play.pieces_m, strict=True):
        cells = "".join(f"{_mm(a):>6}/{_mm(b):<5}" for a, b in zip(mesh, pieces, strict=True))
        print(f"{1e3 * lift:7.1f} {cells}")
    if math.isnan(play.mesh_m.sum() + play.pieces_m.sum()):
        print("  -  : the parts already overlap there unslid, by more than 0.1 mm (interference)")
    print(
        f"the pieces narrow the fit by up to {1e3 * play.narrowing_m:.3f} mm and widen it by "
        f"up to {1e3 * play.widening_m:.3f} mm"
    )


def print_play_survey(args: argparse.Namespace) -> int:
    """``estac-assets play --all``: ``estac.pipeline.play_survey``'s table; exit 1 when CoACD
    crashed on an assembly or its survey failed (a fault)."""
    from estac.pipeline.play_survey import markdown_table, run_survey, summary

    if args.object is not None or args.object_file is not None:
        raise ValueError("play --all measures every assembly: give no object id or --object-file")
    if not (args.sim_seconds > 0 and args.samples > 0):
        raise ValueError("--sim-seconds and --samples must be > 0")
    check_output_path("--out", args.out, ".csv")
    rows = run_survey(catalogue.find_assets_dir(args.assets), args.out, args.ids, args.samples,
                      args.sim_seconds, args.quiet)
    print(markdown_table(rows))
    print(summary(rows))
    return 1 if any(r.status in ("crashed", "failed") for r in rows) else 0


def write_scene(args: argparse.Namespace) -> None:
    """``estac-assets scene``: the twin's MuJoCo scene as one MJCF file, meshes inline."""
    from estac.models.world import SimWorld

    obj = _object(args)
    args.mjcf.parent.mkdir(parents=True, exist_ok=True)
    args.mjcf.write_text(SimWorld(obj).spec.to_xml())
    print(f"{obj.object_id}: {args.mjcf}; open it with: python -m mujoco.viewer --mjcf {args.mjcf}")


def _object(args: argparse.Namespace) -> catalogue.InsertionObject:
    """The object of an ``ID`` / ``--object-file`` pair of arguments (exactly one given)."""
    if (args.object is None) == (args.object_file is None):
        raise ValueError("give an object id or --object-file, not both")
    if args.object_file is not None:
        return catalogue.load_object_file(args.object_file)
    return catalogue.get_object(args.object, assets_dir=args.assets)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="estac-assets", description=__doc__.splitlines()[0])
    add_common_arguments(parser)
    parser.add_argument("--assets", help="AutoMate mesh directory (default: search, see path)")
    parser.add_argument("--manifest", type=Path, default=MANIFEST_PATH, help="file list + sha256")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("path", help="print the AutoMate mesh directory the catalogue uses")
    sub.add_parser("list", help="list object ids with their geometry source")
    f = sub.add_parser("fetch", help="download the pinned AutoMate meshes, sha256-checked")
    f.add_argument("--mirror", help="base URL or directory (default: pinned upstream commit)")
    f.add_argument("--dest", help="destination (default: user cache dir /automate)")
    f.add_argument("--ids", nargs="+", help="only these assembly ids")
    p = sub.add_parser("play", help="lateral play of the fit: meshes vs collision pieces")
    p.add_argument("object", nargs="?", help="object id (or --object-file)")
    p.add_argument("--object-file", type=Path, help="a user object (YAML)")
    p.add_argument("--samples", type=int, default=20000, help="surface samples per mesh")
    p.add_argument("--all", action="store_true",
                   help="survey every AutoMate assembly present (or --ids) into --out")
    p.add_argument("--out", type=Path, default=Path("play-survey.csv"),
                   help="--all: the survey's CSV, resumed if it exists (default play-survey.csv)")
    p.add_argument("--ids", nargs="+", help="--all: only these assembly ids")
    p.add_argument("--sim-seconds", type=float, default=SURVEY_SIM_SECONDS,
                   help="--all: simulated seconds of wiggling timed per assembly")
    add_quiet_argument(p)
    s = sub.add_parser("scene", help="write the twin's MuJoCo scene (MJCF) for mujoco.viewer")
    s.add_argument("object", nargs="?", help="object id (or --object-file)")
    s.add_argument("--object-file", type=Path, help="a user object (YAML)")
    s.add_argument("--mjcf", type=Path, required=True, metavar="OUT.xml", help="file to write")
    m = sub.add_parser("manifest", help="rebuild the manifest from a verified local copy")
    m.add_argument("source", help="directory with NNNNN/asset_*.obj")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    return run_tool("estac-assets", build_parser(), _body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
