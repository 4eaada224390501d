"""Atomic file writes and per-entry locks, so a reader never sees a half-written file.

Every cache entry and run record is written to a temporary file in the same folder and
renamed into place (``os.replace`` is atomic on POSIX). The temporary file is named
``.evalkit-tmp-<pid>@<host>+<random>+<target>.tmp`` and locked by its writer until the
rename, so :func:`evalkit.sweep.clean_stale_tmp` can tell an orphan of a killed evalkit
writer from anything else (it never touches other files). Files get the mode the umask
gives (``0o666 & ~umask``), so a shared cache stays shared. A failed write (disk full, file
size limit, read-only) is a one-line :class:`WriteError` and leaves nothing partial; JSON
is strict (a NaN is a :class:`NonFiniteError`, never a ``NaN`` literal).

Entries that are expensive to compute are produced under an exclusive ``fcntl`` lock on
``<entry>.lock``, so two workers never compute or write the same entry at once; on a
read-only cache an existing entry is read without one (:func:`file_lock`).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import io
import json
import logging
import math
import os
import re
import socket
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterator

from evalkit.errors import EvalkitError, NonFiniteError

log = logging.getLogger(__name__)

TMP_PREFIX = ".evalkit-tmp-"
"""Every temporary file evalkit writes is named ``.evalkit-tmp-<pid>@<host>+<random>+<target>.tmp``:
no other program names files so, and :func:`evalkit.sweep.clean_stale_tmp` removes nothing else."""

_TMP_RE = re.compile(r"^\.evalkit-tmp-(?P<pid>\d+)@(?P<host>[A-Za-z0-9.-]{1,64})\+[a-z0-9_]+\+.*\.tmp$")
_UMASK_LOCK = threading.Lock()


class WriteError(EvalkitError, OSError):
    """A file evalkit could not write (disk full, file size limit, read-only, ...); nothing partial is left."""

    def __init__(self, message: str, code: int | None = None):
        super().__init__(code, message)
        self.message = message

    def __str__(self) -> str:  # OSError would prefix "[Errno N]"
        return self.message




def host_tag() -> str:
    """This host's name as it appears in temporary file names (``[A-Za-z0-9.-]``, at most 64 characters)."""
    name = re.sub(r"[^A-Za-z0-9.-]", "-", socket.gethostname())[:64]
    return name or "unknown-host"


def tmp_owner(name: str) -> tuple[int, str] | None:
    """``(pid, host)`` of the writer of an evalkit temporary file called ``name``; ``None`` for any other name."""
    m = _TMP_RE.match(name)
    return (int(m.group("pid")), m.group("host")) if m else None


def current_umask() -> int:
    """The process umask, read without changing it where the OS allows (Linux: ``/proc/self/status``)."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def open_tmp(directory: str | os.PathLike, target_name: str) -> tuple[int, Path]:
    """Create evalkit's temporary file for ``target_name`` in ``directory``, locked and mode ``0o666 & ~umask``.

    The writer holds an exclusive ``flock`` on it until it is renamed or removed; the name
    carries the writer's pid and host (see :data:`TMP_PREFIX`).

    Returns:
        The open file descriptor (read-write) and the file's path.
    """
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", target_name)[:100]
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f"{TMP_PREFIX}{os.getpid()}@{host_tag()}+",
                               suffix=f"+{safe}.tmp")
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.fchmod(fd, 0o666 & ~current_umask())  # mkstemp makes 0600; a shared cache needs the umask's mode
    except BaseException:
        os.close(fd)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return fd, Path(tmp)


_REASONS = {
    errno.ENOSPC: "no space left on the device (disk full)",
    errno.EDQUOT: "disk quota exceeded",
    errno.EFBIG: "the file size limit is exceeded",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.ENOTDIR: "a part of the path is a file, not a folder",
}


def os_reason(exc: OSError) -> str:
    """A short, human reason for an ``OSError``."""
    return _REASONS.get(exc.errno, exc.strerror or str(exc) or type(exc).__name__)


def write_error(path: str | os.PathLike, exc: OSError) -> WriteError:
    """The one-line error for a failed write of ``path``."""
    if isinstance(exc, WriteError):
        return exc
    return WriteError(f"cannot write {path}: {os_reason(exc)}; nothing was written there "
                      f"(an earlier complete version, if any, is unchanged)", exc.errno)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename.

    A reader sees the old complete file or the new complete one, never a part; a writer
    killed at any point leaves at most its own temporary file, which
    :func:`evalkit.sweep.clean_stale_tmp` removes later.

    Raises:
        WriteError: the file cannot be written (disk full, size limit, read-only, ...);
            no temporary file is left.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = open_tmp(path.parent, path.name)
    except OSError as exc:
        raise write_error(path, exc) from exc
    try:
        # The descriptor (and its flock) stays open until after the rename, so clean_stale_tmp
        # never sees a live writer's file unlocked.
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
            os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise write_error(path, exc) from exc
        raise
    return path


def probe_write(directory: str | os.PathLike) -> None:
    """Create and remove one of evalkit's temporary files in ``directory``; raises ``OSError`` if that fails."""
    fd, tmp = open_tmp(directory, "write-probe")
    os.close(fd)
    tmp.unlink()


def first_non_finite(obj: Any, where: str = "") -> tuple[str, float] | None:
    """``(location, value)`` of the first NaN or infinite number in a JSON-like object, else ``None``."""
    if isinstance(obj, float):
        return None if math.isfinite(obj) else (where or "the value", obj)
    if isinstance(obj, dict):
        for k, v in obj.items():
            found = first_non_finite(v, f"{where}.{k}" if where else str(k))
            if found:
                return found
        return None
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            found = first_non_finite(v, f"{where}[{i}]")
            if found:
                return found
        return None
    np = sys.modules.get("numpy")
    if np is not None and isinstance(obj, (np.ndarray, np.generic)):
        return first_non_finite(obj.tolist(), where)
    return None


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented, strict JSON (no ``NaN``/``Infinity`` literals), atomically.

    Raises:
        NonFiniteError: ``obj`` holds a NaN or infinite number (named by its location);
            nothing is written.
        WriteError: the file cannot be written.
    """
    try:
        text = json.dumps(obj, indent=2, sort_keys=False, allow_nan=False, default=_json_default) + "\n"
    except ValueError as exc:
        found = first_non_finite(obj)
        if found is None:
            raise
        raise NonFiniteError(f"refusing to write {path}: {found[0]} is {found[1]} (not a finite number; "
                             f"records and cache entries are strict JSON)") from exc
    return atomic_write_bytes(path, text.encode())


def npy_bytes(array: Any) -> bytes:
    """One array in ``.npy`` format (no pickled objects)."""
    import numpy as np

    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def atomic_save_npy(path: str | os.PathLike, array: Any) -> Path:
    """Save one array as ``.npy``, atomically."""
    return atomic_write_bytes(path, npy_bytes(array))


_READ_ONLY = (errno.EACCES, errno.EPERM, errno.EROFS)


@contextlib.contextmanager
def file_lock(path: str | os.PathLike) -> Iterator[None]:
    """Hold an exclusive lock on ``<path>.lock`` for the duration of the block.

    On a read-only cache (a frozen, shared, fully populated ``EVALKIT_HOME``) the lock file
    may not be creatable or writable: an existing lock file is then locked through a
    read-only descriptor, and where there is none (or the filesystem refuses the lock) the
    block runs unlocked as long as the entry ``path`` exists, since it is then only read.

    Raises:
        WriteError: the entry does not exist and its folder cannot be written (it could
            never be stored), or the lock file cannot be created for another reason.
    """
    path = Path(path)
    lock_path = Path(f"{path}.lock")
    f = None
    try:
        lock_path.parent.mkdir(parents=True, exist_ok=True)
        f = open(lock_path, "a+")
    except OSError as exc:
        if exc.errno not in _READ_ONLY and exc.errno != errno.ENOENT:
            raise write_error(lock_path, exc) from exc
        with contextlib.suppress(OSError):
            f = open(lock_path, "rb")  # an existing lock file can be locked read-only
        if f is None and not path.exists():
            raise WriteError(f"cannot store {path}: its folder is not writable ({os_reason(exc)}); "
                             f"the entry is not in the cache, so it has to be computed and written",
                             exc.errno) from exc
    if f is None:
        log.debug("read-only cache: reading %s without a lock", path)
        yield
        return
    with f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            locked = True
        except OSError as exc:  # e.g. NFS refuses an exclusive lock on a read-only descriptor
            if not path.exists():
                raise write_error(lock_path, exc) from exc
            log.debug("cannot lock %s (%s): reading %s without a lock", lock_path, os_reason(exc), path)
            locked = False
        try:
            yield
        finally:
            if locked:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def stable_hash(obj: Any, length: int = 16) -> str:
    """A short hex digest of a JSON-serialisable object, independent of key order."""
    text = json.dumps(obj, sort_keys=True, default=_json_default)
    return hashlib.sha256(text.encode()).hexdigest()[:length]


def _json_default(obj: Any) -> Any:
    np = sys.modules.get("numpy")  # an object can only be a numpy one if numpy was imported
    if np is not None and isinstance(obj, np.generic):
        return obj.item()
    if np is not None and isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
