"""Where weights files come from: a local path, an https URL, or ``hf://<repo>/<file>``.

:func:`resolve_weights` turns what the user passed as ``backbone.weights=`` into a local
file. Downloads go under ``$EVALKIT_HOME/weights`` (never inside the package), are written
through a temporary file and a rename, and are checked against a sha256 where the published
file's hash is known. Without network (or with ``EVALKIT_OFFLINE=1``) the error names the
file, where to get it, and where to put it.

``hf://<owner>/<name>[@<revision>]/<path>`` is fetched from
``$HF_ENDPOINT/<owner>/<name>/resolve/<revision>/<path>`` (``HF_ENDPOINT`` defaults to
``https://huggingface.co``; ``HF_TOKEN`` is sent as a bearer token when set).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import re
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from evalkit import paths
from evalkit.errors import CheckpointError
from evalkit.fileio import WriteError, atomic_write_bytes, open_tmp, sha256_file, write_error

log = logging.getLogger(__name__)

HF_DEFAULT_ENDPOINT = "https://huggingface.co"
DOWNLOAD_TIMEOUT_S = 60.0
_CHUNK = 1 << 20


@dataclass(frozen=True)
class PublishedWeights:
    """A published weights file a backbone can fetch by default.

    Attributes:
        uri: ``https://...`` or ``hf://<repo>[@<rev>]/<file>``.
        sha256: Hex sha256 of the published file, where it is known, or its first 8+ hex
            digits where only those are published (torchvision's file names carry them);
            ``None`` otherwise (the hash is then recorded on first download and checked on
            later use).
        homepage: Where a person finds the file (the release page).
    """

    uri: str
    sha256: str | None = None
    homepage: str = ""


@dataclass(frozen=True)
class ResolvedWeights:
    """A weights file on local disk, with where it came from.

    Attributes:
        path: The local file.
        source: What was asked for (a path, URL or ``hf://`` URI).
        sha256: Hex sha256 of the file's bytes.
    """

    path: Path
    source: str
    sha256: str


def weights_dir() -> Path:
    """``$EVALKIT_HOME/weights``, created on first use."""
    return paths.subdir("weights")


def is_remote(uri: str) -> bool:
    """Whether ``uri`` is an ``http(s)://`` URL or an ``hf://`` URI."""
    return uri.startswith(("https://", "http://", "hf://"))


_HF_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]{0,95}$")
_HF_REV = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._+/-]{0,199}$")


def parse_hf(uri: str) -> tuple[str, str, str]:
    """``hf://owner/name[@rev]/path/to/file`` -> ``(repo, revision, path)``.

    Owner and name are checked against the hub's rules (letters, digits, ``-``, ``_``,
    ``.``; no ``..``), the revision is a branch, tag or commit (``/`` allowed, ``..`` not),
    and no component of the file path may be ``..``: nothing a URI says can lead outside
    ``$EVALKIT_HOME/weights``.

    Raises:
        CheckpointError: the URI does not name a repository and a file, or names them
            with characters or ``..`` components the hub does not allow.
    """
    rest = uri[len("hf://"):]
    parts = rest.split("/")
    if len(parts) < 3 or not all(parts):
        raise CheckpointError(f"bad weights URI '{uri}': expected hf://<owner>/<name>[@<revision>]/<file>")
    owner, name = parts[0], parts[1]
    name, at, rev = name.partition("@")
    file_parts = parts[2:]
    if at and not rev:
        raise CheckpointError(f"bad weights URI '{uri}': empty revision after '@'")
    for label, value in (("owner", owner), ("repository name", name)):
        if not _HF_NAME.match(value) or ".." in value:
            raise CheckpointError(f"bad weights URI '{uri}': {label} '{value}' is not a hub name "
                                  f"(letters, digits, '-', '_', '.'; no '..')")
    rev = rev or "main"
    if not _HF_REV.match(rev) or ".." in rev or "//" in rev or rev.endswith("/"):
        raise CheckpointError(f"bad weights URI '{uri}': revision '{rev}' is not a branch, tag or commit")
    if any(p in (".", "..") for p in file_parts) or any("\x00" in p or "\\" in p for p in file_parts):
        raise CheckpointError(f"bad weights URI '{uri}': the file path may not hold '.' or '..' components "
                              f"(it must stay inside the repository)")
    return f"{owner}/{name}", rev, "/".join(file_parts)


def download_url(uri: str) -> str:
    """The https URL a weights URI is fetched from."""
    if uri.startswith("hf://"):
        repo, rev, file = parse_hf(uri)
        endpoint = os.environ.get("HF_ENDPOINT", HF_DEFAULT_ENDPOINT).rstrip("/")
        return f"{endpoint}/{repo}/resolve/{urllib.parse.quote(rev, safe='')}/{urllib.parse.quote(file)}"
    return uri


def local_path(uri: str) -> Path:
    """Where the download of ``uri`` lives under ``$EVALKIT_HOME/weights``.

    ``hf://o/n@rev/f`` -> ``weights/hf/o/n/rev/f``; ``https://host/a/b.pth`` -> ``weights/url/host/a/b.pth``
    (``.`` and ``..`` segments of a URL's path are dropped; user and password are not part
    of the path). The result always lies inside ``weights/`` (:func:`evalkit.paths.inside`).

    Raises:
        CheckpointError: the URI names no file, or a path that would lead outside ``weights/``.
    """
    root = weights_dir()
    try:
        if uri.startswith("hf://"):
            repo, rev, file = parse_hf(uri)
            return paths.inside(root, "hf", *repo.split("/"), *rev.split("/"), *file.split("/"),
                                what="weights file")
        u = urllib.parse.urlparse(uri)
        parts = [p for p in u.path.split("/") if p not in ("", ".", "..")]
        if not parts:
            raise CheckpointError(f"weights URL '{uri}' names no file")
        try:
            host, port = u.hostname, u.port
        except ValueError as exc:  # a port that is not a number
            raise CheckpointError(f"bad weights URL '{uri}': {exc}") from exc
        if not host or not re.match(r"^[A-Za-z0-9._\[\]:-]+$", host) or host.strip(".") == "":
            raise CheckpointError(f"bad weights URL '{uri}': no valid host name")
        netloc = host.replace(":", "_") + (f"_{port}" if port else "")
        return paths.inside(root, "url", netloc, *parts, what="weights file")
    except paths.PathEscapeError as exc:
        raise CheckpointError(f"bad weights URI '{uri}': {exc}") from exc


def is_present(uri: str) -> bool:
    """Whether the file ``uri`` names is on local disk (downloaded before, or a local path)."""
    if is_remote(uri):
        return local_path(uri).is_file()
    return Path(uri).expanduser().is_file()


def resolve_weights(spec: str, sha256: str | None = None, homepage: str = "") -> ResolvedWeights:
    """Turn a local path, URL or ``hf://`` URI into a verified local file.

    Args:
        spec: What the user passed as ``weights``.
        sha256: The published file's hash (or its first 8+ hex digits), if known; a
            mismatch is an error.
        homepage: Where to get the file by hand (quoted in errors).

    Returns:
        The local file, its source and sha256.

    Raises:
        CheckpointError: the file is missing, cannot be downloaded, or fails its hash check.
    """
    if not is_remote(spec):
        path = Path(spec).expanduser()
        if not path.is_file():
            raise CheckpointError(f"weights file not found: {path}")
        digest = sha256_file(path)
        _check_sha(path, digest, sha256, spec)
        return ResolvedWeights(path, str(spec), digest)
    dest = local_path(spec)
    if dest.is_file():
        digest = sha256_file(dest)
        _check_sha(dest, digest, sha256 or _recorded_sha(dest), spec)
        log.info("weights %s: using the local copy %s", spec, dest)
        return ResolvedWeights(dest, spec, digest)
    digest = _download(spec, dest, sha256, homepage)
    return ResolvedWeights(dest, spec, digest)


def _recorded_sha(dest: Path) -> str | None:
    side = dest.with_name(dest.name + ".sha256")
    return side.read_text().split()[0] if side.is_file() else None


def sha_matches(digest: str, expected: str) -> bool:
    """Whether ``digest`` is the full hex sha256 ``expected``, or starts with it (8+ hex digits)."""
    expected = expected.strip().lower()
    if len(expected) < 8 or len(expected) > 64 or any(c not in "0123456789abcdef" for c in expected):
        raise CheckpointError(f"bad published sha256 '{expected}': expected 8 to 64 hex digits")
    return digest.lower().startswith(expected)


def _check_sha(path: Path, digest: str, expected: str | None, spec: str) -> None:
    if expected and not sha_matches(digest, expected):
        raise CheckpointError(
            f"weights file {path} (from {spec}) has sha256 {digest}, but the published file has "
            f"{expected}; delete it and fetch it again"
        )


def _unreachable(spec: str, url: str, dest: Path, homepage: str, why: str) -> CheckpointError:
    where = f" (the backbone's weights are released at {homepage})" if homepage else ""
    return CheckpointError(
        f"cannot download weights file '{Path(dest).name}' from {url}: {why}. "
        f"Get it by hand from {url}{where}, put it at {dest}, "
        f"or pass backbone.weights=<local path>"
    )


def _download(spec: str, dest: Path, sha256: str | None, homepage: str) -> str:
    url = download_url(spec)
    if os.environ.get("EVALKIT_OFFLINE", "").lower() in ("1", "true", "yes") or (
        spec.startswith("hf://") and os.environ.get("HF_HUB_OFFLINE", "").lower() in ("1", "true", "yes")
    ):
        raise _unreachable(spec, url, dest, homepage, "offline mode is set")
    headers = {"User-Agent": "evalkit"}
    token = os.environ.get("HF_TOKEN")
    if spec.startswith("hf://") and token:
        headers["Authorization"] = f"Bearer {token}"
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = open_tmp(dest.parent, dest.name)  # evalkit's name: clean_stale_tmp removes it if killed
    except OSError as exc:
        raise write_error(dest, exc) from exc
    log.info("downloading %s -> %s", url, dest)
    h = hashlib.sha256()
    try:
        with os.fdopen(fd, "wb") as f:
            try:
                req = urllib.request.Request(url, headers=headers)
                with urllib.request.urlopen(req, timeout=DOWNLOAD_TIMEOUT_S) as resp:
                    while block := resp.read(_CHUNK):
                        h.update(block)
                        try:
                            f.write(block)
                        except OSError as exc:  # the disk, not the network
                            raise write_error(dest, exc) from exc
                    try:
                        f.flush()
                        os.fsync(f.fileno())
                    except OSError as exc:
                        raise write_error(dest, exc) from exc
            except WriteError:
                raise
            except urllib.error.HTTPError as exc:
                raise _unreachable(spec, url, dest, homepage, f"HTTP {exc.code} {exc.reason}") from exc
            except (urllib.error.URLError, OSError, TimeoutError) as exc:
                reason = getattr(exc, "reason", exc)
                raise _unreachable(spec, url, dest, homepage, f"unreachable ({reason})") from exc
            digest = h.hexdigest()
            if sha256 and not sha_matches(digest, sha256):
                raise CheckpointError(
                    f"downloaded {url} has sha256 {digest}, but the published file has {sha256}; "
                    f"nothing was kept (a partial or tampered download?)"
                )
            try:
                os.replace(tmp, dest)
            except OSError as exc:
                raise write_error(dest, exc) from exc
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    atomic_write_bytes(dest.with_name(dest.name + ".sha256"), f"{digest}  {url}\n".encode())
    log.info("downloaded %s (sha256 %s)", dest, digest)
    return digest
