"""Cache entries that are verified on every read, and checks against garbage values.

Every file evalkit caches (demo sets, re-rendered frames, embeddings) is written with a
sidecar ``<entry>.sha256`` holding the sha256 of the entry's bytes, its array shapes and
dtypes. The sidecar is written first and the entry renamed into place after it, both
atomically, so a complete entry always has its sidecar. On read, :func:`load_checked`
recomputes the checksum and checks the arrays; an entry that fails (truncated, garbled, no
sidecar, non-finite values where numbers are expected) is named in a warning, moved aside to
``<entry>.bad-<UTC time>`` and reported as missing, so the caller recomputes it. Nothing bad
is ever used.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import json
import logging
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from evalkit.errors import NonFiniteError
from evalkit.fileio import atomic_write_bytes, npy_bytes

log = logging.getLogger(__name__)

SIDECAR_FORMAT = 1


def require_finite(array: Any, what: str) -> None:
    """Raise :class:`NonFiniteError` naming ``what`` if a float array holds NaN or inf."""
    a = np.asarray(array)
    if a.dtype.kind in "fc" and a.size and not np.isfinite(a).all():
        bad = int(a.size - np.isfinite(a).sum())
        raise NonFiniteError(f"{what}: {bad} of {a.size} values are NaN or inf; no record written")


def sidecar_path(path: str | os.PathLike) -> Path:
    """Where the checksum of ``path`` lives."""
    return Path(f"{path}.sha256")


def _describe(arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    return {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in arrays.items()}


def _npz_bytes(arrays: dict[str, np.ndarray], compressed: bool) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


def _save(path: Path, data: bytes, arrays: dict[str, np.ndarray]) -> Path:
    meta = {"format": SIDECAR_FORMAT, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data),
            "arrays": _describe(arrays)}
    atomic_write_bytes(sidecar_path(path), (json.dumps(meta, indent=1) + "\n").encode())
    return atomic_write_bytes(path, data)


def save_checked_npy(path: str | os.PathLike, array: np.ndarray) -> Path:
    """Save one array as ``.npy`` with its checksum sidecar, atomically."""
    array = np.ascontiguousarray(array)
    return _save(Path(path), npy_bytes(array), {"array": array})


def save_checked_npz(path: str | os.PathLike, compressed: bool = False, **arrays: np.ndarray) -> Path:
    """Save arrays as ``.npz`` with the checksum sidecar, atomically."""
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    return _save(Path(path), _npz_bytes(arrays, compressed), arrays)


def move_aside(path: str | os.PathLike, reason: str) -> Path:
    """Rename a bad entry (and its sidecar) to ``<entry>.bad-<time>``; warn naming both."""
    path = Path(path)
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    aside = path.with_name(f"{path.name}.bad-{stamp}")
    try:
        os.replace(path, aside)
    except FileNotFoundError:
        pass
    side = sidecar_path(path)
    if side.exists():
        os.replace(side, Path(f"{aside}.sha256"))
    log.warning("bad cache entry %s (%s): moved to %s; it is computed again", path, reason, aside)
    return aside


def load_checked(path: str | os.PathLike, kind: str = "npy", finite: bool = True, adopt: bool = False) -> Any:
    """A verified entry, or ``None`` when it is missing or bad (a bad one is moved aside).

    Args:
        path: The entry.
        kind: ``npy`` (returns the array) or ``npz`` (returns a dict of arrays).
        finite: Also refuse float arrays with NaN or inf (every cached number evalkit uses).
        adopt: An ``npz`` written before entries had sidecars is kept if every member reads
            back (zip checks each member's CRC-32) and passes ``finite``: its sidecar is
            written now. For entries that take long to remake (demo sets).
    """
    path = Path(path)
    if not path.exists():
        return None
    if adopt and kind == "npz" and not sidecar_path(path).exists():
        return _adopt(path, finite)
    reason = _problem(path, kind, finite)
    if isinstance(reason, str):
        move_aside(path, reason)
        return None
    return reason


def _adopt(path: Path, finite: bool) -> Any:
    data = path.read_bytes()
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        move_aside(path, f"cannot be read: {type(exc).__name__}: {exc}")
        return None
    bad = [k for k, a in arrays.items() if finite and a.dtype.kind in "fc" and a.size and not np.isfinite(a).all()]
    if bad:
        move_aside(path, f"{bad[0]} holds NaN or inf")
        return None
    meta = {"format": SIDECAR_FORMAT, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data),
            "arrays": _describe(arrays), "adopted": True}
    atomic_write_bytes(sidecar_path(path), (json.dumps(meta, indent=1) + "\n").encode())
    log.info("cache entry %s predates checksums: every member read back intact; sidecar written", path)
    return arrays


def _problem(path: Path, kind: str, finite: bool) -> Any:
    """The loaded entry, or a string saying what is wrong with it."""
    side = sidecar_path(path)
    try:
        meta = json.loads(side.read_text())
        expected = str(meta["sha256"])
    except FileNotFoundError:
        return "no checksum sidecar (written by an older evalkit, or cut short)"
    except (ValueError, KeyError, TypeError):
        return f"unreadable checksum sidecar {side.name}"
    data = path.read_bytes()
    if hashlib.sha256(data).hexdigest() != expected:
        return f"checksum mismatch ({len(data)} bytes, sidecar says {meta.get('bytes')}): truncated or garbled"
    try:
        if kind == "npy":
            arrays = {"array": np.load(io.BytesIO(data), allow_pickle=False)}
        else:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        return f"cannot be read: {type(exc).__name__}: {exc}"
    if _describe(arrays) != meta.get("arrays"):
        return "shapes or dtypes differ from the sidecar's"
    if finite:
        for name, a in arrays.items():
            if a.dtype.kind in "fc" and a.size and not np.isfinite(a).all():
                return f"{'the array' if kind == 'npy' else name} holds NaN or inf"
    return arrays["array"] if kind == "npy" else arrays
