"""The AutoMate meshes (never part of the repository): where they live, and how to fetch them.

``fetch`` reads the pinned file list with sha256 sums (``automate_manifest.json`` beside this
module), downloads each missing file from ``--mirror`` (default: the pinned upstream commit of
IsaacGymEnvs on GitHub; any URL urllib opens, or a local directory laid out like the upstream
mesh folder), checks its sha256 and only then moves it into place.
"""

from __future__ import annotations

import hashlib
import json
import logging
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
