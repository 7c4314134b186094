"""estac-assets: fetch, list and locate the AutoMate meshes (never part of the repository).

Examples::

    estac-assets path                    # where the catalogue finds the meshes, or "none"
    estac-assets list                    # every object id, with its geometry source
    estac-assets fetch                   # download the pinned upstream commit to the user cache
    estac-assets fetch --ids 00015 00346 --mirror file:///data/automate --dest /tmp/automate
    estac-assets play 00015              # the fit's lateral play: meshes vs collision pieces

``fetch`` reads the pinned file list with sha256 sums (``automate_manifest.json`` beside this
module), downloads each missing file from ``--mirror`` (default: the pinned upstream commit of
IsaacGymEnvs on GitHub; any URL urllib opens, or a local directory laid out like the upstream
mesh folder), checks its sha256 and only then moves it into place.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import os
import shutil
import urllib.parse
import urllib.request
from collections.abc import Sequence
from pathlib import Path

log = logging.getLogger(__name__)

AUTOMATE_PLUG = "asset_plug.obj"
AUTOMATE_SOCKET = "asset_socket.obj"
MANIFEST_PATH = Path(__file__).with_name("automate_manifest.json")
CACHE_ENV = "ESTAC_CACHE"


def user_cache_dir() -> Path:
    """$ESTAC_CACHE, else $XDG_CACHE_HOME/estac, else ~/.cache/estac (not created here)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "estac"


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def load_manifest(path: Path = MANIFEST_PATH) -> dict:
    """``{"upstream": {...}, "files": {relative path: sha256}}``."""
    try:
        manifest = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read asset manifest {path}: {exc}") from exc
    if not isinstance(manifest.get("files"), dict):
        raise ValueError(f"asset manifest {path} has no 'files' mapping")
    return manifest


def upstream_url(manifest: dict) -> str:
    up = manifest["upstream"]
    return f"https://raw.githubusercontent.com/{up['repo']}/{up['commit']}/{up['path']}"


def _as_url(mirror: str) -> str:
    """A URL for ``mirror``: unchanged if it has a scheme, else a local directory as file://."""
    if urllib.parse.urlparse(mirror).scheme in ("http", "https", "file", "ftp"):
        return mirror.rstrip("/")
    return Path(mirror).expanduser().resolve().as_uri()


def fetch(
    dest: Path,
    *,
    mirror: str | None = None,
    ids: Sequence[str] | None = None,
    manifest_path: Path = MANIFEST_PATH,
    timeout_s: float = 60.0,
) -> list[Path]:
    """Download the manifest's files (only ``ids`` if given) into ``dest``; returns new files.

    Files already in ``dest`` with the right sha256 are kept. A download whose sha256 differs
    from the manifest is deleted and raises ValueError; nothing unchecked is left in ``dest``.
    """
    manifest = load_manifest(manifest_path)
    files: dict[str, str] = manifest["files"]
    if ids:
        unknown = sorted(set(ids) - {rel.split("/")[0] for rel in files})
        if unknown:
            raise ValueError(f"ids not in the asset manifest: {', '.join(unknown)}")
        files = {rel: sha for rel, sha in files.items() if rel.split("/")[0] in ids}
    base = _as_url(mirror) if mirror else upstream_url(manifest)
    written: list[Path] = []
    for rel, expected in sorted(files.items()):
        target = dest / rel
        if target.is_file() and sha256_file(target) == expected:
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_name(target.name + ".part")
        url = f"{base}/{urllib.parse.quote(rel)}"
        log.info("fetching %s", url)
        try:
            with (
                urllib.request.urlopen(url, timeout=timeout_s) as response,
                partial.open("wb") as out,
            ):
                shutil.copyfileobj(response, out)
        except OSError as exc:  # URLError is an OSError
            partial.unlink(missing_ok=True)
            raise OSError(f"cannot download {url}: {exc}") from exc
        got = sha256_file(partial)
        if got != expected:
            partial.unlink()
            raise ValueError(f"sha256 mismatch for {rel} from {url}: want {expected}, got {got}")
        partial.replace(target)
        written.append(target)
    return written


def write_manifest(source_dir: Path, upstream: dict, path: Path = MANIFEST_PATH) -> int:
    """(Re)build the manifest (the NNNNN/*.obj meshes) from a verified copy; returns the count."""
    files = {
        p.relative_to(source_dir).as_posix(): sha256_file(p)
        for p in sorted(source_dir.glob("[0-9]*/*.obj"))
        if p.is_file()
    }
    if not files:
        raise ValueError(f"no assembly folders (NNNNN/...) in {source_dir}")
    path.write_text(json.dumps({"upstream": upstream, "files": files}, indent=1) + "\n")
    return len(files)


def _body(args: argparse.Namespace) -> int:
    from models import catalogue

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
    elif args.command == "play":
        print_fit_play(args)
    else:  # manifest
        upstream = load_manifest(args.manifest)["upstream"]
        count = write_manifest(Path(args.source), upstream, Path(args.manifest))
        print(f"{count} files hashed into {args.manifest}")
    return 0


def _mm(value_m: float) -> str:
    return "-" if math.isnan(value_m) else f"{1e3 * value_m:.3f}"


def print_fit_play(args: argparse.Namespace) -> None:
    """``estac-assets play``: the table of ``models.fit_play.measure_fit_play``, in mm."""
    from models import catalogue
    from models.collision import collision_geometry
    from models.fit_play import measure_fit_play

    if (args.object is None) == (args.object_file is None):
        raise ValueError("give an object id or --object-file, not both")
    if args.samples < 100:
        raise ValueError(f"--samples must be >= 100, got {args.samples}")
    if args.object_file is not None:
        obj = catalogue.load_object_file(args.object_file)
    else:
        obj = catalogue.get_object(args.object, assets_dir=args.assets)
    geometry = collision_geometry(obj)
    play = measure_fit_play(obj, geometry, samples=args.samples)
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


def build_parser() -> argparse.ArgumentParser:
    from pipeline.cli import add_common_arguments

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
    m = sub.add_parser("manifest", help="rebuild the manifest from a verified local copy")
    m.add_argument("source", help="directory with NNNNN/asset_*.obj")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from pipeline.cli import run_tool

    return run_tool("estac-assets", build_parser(), _body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
