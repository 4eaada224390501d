"""Loading checkpoints safely and exactly.

Files are read with ``torch.load(..., weights_only=True)``: a pickle that would run code
is refused. Each backbone family passes the file through a filter that finds the encoder
state dict, strips known prefixes and drops keys that are not part of the encoder; the
result is then loaded strictly: any other missing or unexpected key, or a shape mismatch,
is an error that names the keys.
"""

from __future__ import annotations

import argparse
import logging
import os
import pickle
import re
import warnings
from pathlib import Path
from typing import Any, Callable, Iterable

import torch

from evalkit.errors import CheckpointError

log = logging.getLogger(__name__)

# Benign globals the MAE-family training scripts pickle into their checkpoints.
SAFE_GLOBALS: list[Any] = [argparse.Namespace]

Filter = Callable[[Any], dict[str, torch.Tensor]]


_TORCH_LEGACY_MAGIC = b"\x8a\x0a\x6c\xfc\x9c\x46\xf9\x20\x6a\xa8\x50\x19"
"""A legacy (pre-zip) ``torch.save`` file begins with a pickle of this magic number (0x1950a86a20f9469cfc6c)."""


def read_checkpoint(path: str | os.PathLike) -> Any:
    """Read a ``.pth``/``.pt``/``.bin`` (weights-only unpickling) or safetensors file.

    Safetensors files are recognised by their header, whatever their suffix. Unpickling
    allows only :data:`SAFE_GLOBALS` besides tensors and containers; a plain Python pickle
    (not written by ``torch.save``) is refused without being unpickled.

    Raises:
        CheckpointError: the file is missing, empty, not a checkpoint, unreadable, or needs
            arbitrary unpickling; always one line with the reason.
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise CheckpointError(f"weights file not found: {path}")
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(32)
    except OSError as exc:
        raise CheckpointError(f"cannot read weights file {path}: {exc.strerror or exc}") from exc
    if size == 0:
        raise CheckpointError(f"cannot read weights file {path}: the file is empty (0 bytes; "
                              f"an interrupted download or copy?)")
    if path.suffix == ".safetensors" or _looks_like_safetensors(head, size):
        from safetensors.torch import load_file

        try:
            return load_file(str(path))
        except Exception as exc:  # SafetensorError, a truncated header, ...
            raise CheckpointError(f"cannot read safetensors file {path}: {_first_line(exc)}") from exc
    if not (head.startswith(b"PK\x03\x04") or (head[:1] == b"\x80" and _TORCH_LEGACY_MAGIC in head)):
        if head[:1] == b"\x80":  # a pickle protocol marker, without torch's magic number
            raise CheckpointError(
                f"refusing to load {path}: it is a plain Python pickle, not a torch.save or safetensors "
                f"file, and reading it needs arbitrary unpickling, which could run code; nothing in it "
                f"was run; re-save it with torch.save(state_dict) or as safetensors")
        raise CheckpointError(
            f"cannot read weights file {path}: not a PyTorch checkpoint (torch.save) or safetensors "
            f"file; it begins with {head[:16]!r}")
    try:
        with warnings.catch_warnings(), torch.serialization.safe_globals(SAFE_GLOBALS):
            # torch warns about pickle protocols it "might not support"; the outcome is what counts
            warnings.filterwarnings("ignore", category=UserWarning, module=r"torch(\.|$)")
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            f"refusing to load {path}: it needs arbitrary unpickling, which could run code "
            f"({_unpickling_problem(str(exc))}; allowed besides tensors and containers: "
            f"{', '.join(_qualname(g) for g in SAFE_GLOBALS)}); nothing in it was run; "
            f"re-save it as a plain state dict or safetensors"
        ) from exc
    except Exception as exc:
        raise CheckpointError(f"cannot read weights file {path}: {_read_problem(exc)}") from exc


def _first_line(exc: BaseException) -> str:
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    line = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    return line[:200] or type(exc).__name__


def _read_problem(exc: BaseException) -> str:
    """Why ``torch.load`` failed, in a few words: torch's own text where it says something."""
    if isinstance(exc, EOFError):
        return "the file ends too early (truncated?)"
    if isinstance(exc, (KeyError, IndexError, AttributeError, TypeError)) or not str(exc).strip():
        detail = str(exc).strip()
        return (f"the file is damaged or not a checkpoint ({type(exc).__name__}"
                f"{': ' + detail[:80] if detail else ''} while unpickling)")
    line = _first_line(exc).split(". ")[0].rstrip(".")  # torch's first sentence; the rest is advice
    if "PytorchStreamReader" in line or "zip archive" in line:
        return f"the zip archive is truncated or damaged ({line})"
    return line


def _unpickling_problem(message: str) -> str:
    """The part of torch's weights-only refusal that names what the file needs."""
    message = re.sub(r"\x1b\[[0-9;]*m", "", message)
    m = re.search(r"GLOBAL ([\w.]+)", message)
    if m:
        return f"it needs the global {m.group(1)}"
    m = re.search(r"Unsupported operand (\d+)", message)
    if m:
        return f"it uses pickle opcode {m.group(1)}, which weights-only loading does not allow"
    _, _, rest = message.partition("WeightsUnpickler error:")
    rest = rest.split("Check the documentation")[0]
    line = next((ln.strip() for ln in rest.splitlines() if ln.strip()), "")
    return line[:200] or "the weights-only unpickler refused it"


def _qualname(obj: Any) -> str:
    return f"{obj.__module__}.{obj.__qualname__}"


def _looks_like_safetensors(head: bytes, size: int) -> bool:
    """A safetensors file whatever its name: an 8-byte little-endian header length, then JSON."""
    if len(head) < 9 or head[:2] == b"PK":  # PK: torch.save's zip archive
        return False
    n = int.from_bytes(head[:8], "little")
    return head[8:9] == b"{" and 0 < n < size


def strip_prefixes(state_dict: dict[str, torch.Tensor], prefixes: Iterable[str]) -> dict[str, torch.Tensor]:
    """Remove any of ``prefixes`` from the start of each key, repeatedly (``module.backbone.``)."""
    prefixes = tuple(prefixes)
    out = {}
    for k, v in state_dict.items():
        changed = True
        while changed:
            changed = False
            for p in prefixes:
                if k.startswith(p):
                    k, changed = k[len(p) :], True
        out[k] = v
    return out


def drop_keys(
    state_dict: dict[str, torch.Tensor], patterns: Iterable[str]
) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Drop keys equal to a pattern, or starting with it when the pattern ends in ``*`` or ``.``."""
    patterns = tuple(patterns)

    def match(k: str) -> bool:
        for p in patterns:
            if p.endswith("*") and k.startswith(p[:-1]):
                return True
            if p.endswith(".") and k.startswith(p):
                return True
            if k == p:
                return True
        return False

    kept = {k: v for k, v in state_dict.items() if not match(k)}
    return kept, sorted(set(state_dict) - set(kept))


def mae_filter(ckpt: Any) -> dict[str, torch.Tensor]:
    """The MAE-format filter: ``{'model': state_dict, ...}`` (or a bare state dict).

    Strips ``module.``; drops ``mask_token`` and ``decoder_*`` (the pretraining decoder).
    """
    if isinstance(ckpt, dict) and "model" in ckpt and isinstance(ckpt["model"], dict):
        sd = ckpt["model"]
    elif isinstance(ckpt, dict) and all(isinstance(v, torch.Tensor) for v in ckpt.values()):
        sd = ckpt
    else:
        keys = sorted(ckpt)[:10] if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(f"not an MAE-format checkpoint: expected a 'model' entry, found {keys}")
    sd = strip_prefixes(sd, ["module."])
    sd, _ = drop_keys(sd, ["mask_token", "decoder_*"])
    return sd


def load_strict(
    model: torch.nn.Module, state_dict: dict[str, torch.Tensor], source: str, assign: bool = False
) -> None:
    """Load ``state_dict`` into ``model``; any missing/unexpected key or shape mismatch is an error.

    With ``assign`` (for a model built on the ``meta`` device) the file's tensors become the
    model's, cast to the model's dtypes, instead of being copied into initialised ones.

    Raises:
        CheckpointError: naming the offending keys.
    """
    own = model.state_dict()
    missing = sorted(set(own) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(own))
    shapes = [
        f"{k}: file {tuple(state_dict[k].shape)} vs model {tuple(own[k].shape)}"
        for k in sorted(set(own) & set(state_dict))
        if tuple(state_dict[k].shape) != tuple(own[k].shape)
    ]
    problems = []
    if missing:
        problems.append(f"missing keys {_short(missing)}")
    if unexpected:
        problems.append(f"unexpected keys {_short(unexpected)}")
    if shapes:
        problems.append(f"shape mismatch {_short(shapes)}")
    if problems:
        raise CheckpointError(f"{source} does not match {type(model).__name__}: " + "; ".join(problems))
    if assign:
        state_dict = {k: v.detach().to(dtype=own[k].dtype).contiguous() for k, v in state_dict.items()}
    model.load_state_dict(state_dict, strict=True, assign=assign)


def _short(items: list[str], n: int = 8) -> str:
    shown = ", ".join(items[:n])
    return f"[{shown}{', ...' if len(items) > n else ''}] ({len(items)})"
