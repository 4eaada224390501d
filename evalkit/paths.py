"""Where evalkit keeps data: demos, rendered frames, embeddings and weights live under one root.

Every path evalkit builds from user or remote input (URLs, hub names and revisions, task,
camera and backbone names) goes through :func:`inside`, which refuses any part that would
lead out of its root (``..``, an absolute part, a symlink that points elsewhere) with a
one-line :class:`~evalkit.errors.EvalkitError`.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

from evalkit.errors import EvalkitError


class PathEscapeError(EvalkitError, ValueError):
    """A path built from user or remote input that would lead outside its root."""


class NotWritableError(EvalkitError, OSError):
    """A folder evalkit must write to that is a file, read-only, or cannot be created."""

    def __init__(self, message: str, code: int | None = None):
        super().__init__(code, message)
        self.message = message

    def __str__(self) -> str:  # OSError would prefix "[Errno N]"
        return self.message


def evalkit_home() -> Path:
    """The data root: ``$EVALKIT_HOME`` or ``~/.cache/evalkit``. Never inside the package."""
    root = os.environ.get("EVALKIT_HOME")
    path = Path(root).expanduser() if root else Path.home() / ".cache" / "evalkit"
    return path


def subdir(*parts: str) -> Path:
    """A folder under the data root, created on first use.

    Raises:
        PathEscapeError: a part would lead outside the data root (see :func:`inside`).
    """
    path = inside(evalkit_home(), *parts, what="cache folder")
    path.mkdir(parents=True, exist_ok=True)
    return path


def _components(text: str) -> list[str]:
    return (text.replace(os.sep, "/") if os.sep != "/" else text).split("/")


def inside(root: str | os.PathLike, *parts: str | os.PathLike, what: str = "path") -> Path:
    """``root / parts...``, guaranteed to stay inside ``root``.

    Each part may hold several ``/``-separated components. Empty and ``.`` components are
    dropped; a ``..`` component, an absolute part, a NUL byte, or a path that (following
    symlinks that already exist) resolves outside ``root`` is refused. ``root`` itself may
    be a symlink.

    Args:
        root: The folder the result must stay in.
        *parts: Components from user or remote input.
        what: What the path is for, quoted in the error (``"weights file"``).

    Returns:
        The joined path (not resolved: symlinks inside ``root`` are kept as they are).

    Raises:
        PathEscapeError: naming the offending input and the root.
    """
    root = Path(root)
    shown = "/".join(os.fspath(p) if not isinstance(p, bytes) else os.fsdecode(p) for p in parts)
    clean: list[str] = []
    for part in parts:
        text = os.fsdecode(part) if isinstance(part, bytes) else os.fspath(part)
        if "\x00" in text:
            raise PathEscapeError(f"refusing {what} {shown!r}: it contains a NUL byte")
        if os.path.isabs(text) or text.startswith("~"):
            raise PathEscapeError(f"refusing {what} '{shown}': '{text}' is an absolute path; "
                                  f"it must stay inside {root}")
        for comp in _components(text):
            if comp in ("", "."):
                continue
            if comp == "..":
                raise PathEscapeError(f"refusing {what} '{shown}': '..' would lead outside {root}")
            clean.append(comp)
    path = root.joinpath(*clean)
    real_root = Path(os.path.realpath(root))
    real = Path(os.path.realpath(path))
    if real != real_root and real_root not in real.parents:
        raise PathEscapeError(f"refusing {what} '{shown}': {path} resolves to {real}, outside {real_root}")
    return path


def check_writable(path: str | os.PathLike, what: str, allow_read_only: bool = False) -> bool:
    """Check, before any work, that evalkit can write under the folder ``path``.

    The folder (and its parents) is created when missing, then a temporary file is created
    and removed in it. Meant for the CLI's start: ``check_writable(results_dir, "results_dir")``,
    ``check_writable(evalkit_home(), "EVALKIT_HOME", allow_read_only=True)``.

    Args:
        path: The folder.
        what: Its name in the error (``"results_dir"``, ``"EVALKIT_HOME"``).
        allow_read_only: Accept an existing folder that is read-only (a frozen, fully
            populated cache is still read) and return ``False`` instead of raising.

    Returns:
        ``True`` when the folder is writable; ``False`` when it is read-only and
        ``allow_read_only`` is set.

    Raises:
        NotWritableError: one line, when the path (or a parent) is a file, or the folder
        cannot be created or written.
    """
    path = Path(path).expanduser()
    for p in (path, *path.parents):
        if p.exists() or p.is_symlink():
            if not p.is_dir():
                where = "" if p == path else f" ({p} is a file)"
                raise NotWritableError(f"{what} {path} is not a folder{where}; "
                                       f"point {what} at a folder evalkit can write to", errno.ENOTDIR)
            break
    existed = path.is_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise NotWritableError(f"{what} {path} cannot be created: {exc.strerror or exc}", exc.errno) from exc
    from evalkit.fileio import probe_write

    try:
        probe_write(path)
    except OSError as exc:
        if allow_read_only and existed and exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
            return False
        raise NotWritableError(f"{what} {path} is not writable: {exc.strerror or exc}", exc.errno) from exc
    return True
