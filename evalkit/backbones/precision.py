"""``precision=auto``: bf16 only where a short probe shows it is faster than fp32 here.

bf16 autocast is fast on CUDA and on CPUs with native bf16 (AMX, AVX512-BF16). On a CPU
with AVX2 only, PyTorch emulates it and a ViT runs several times *slower* than in fp32.
:func:`resolve_precision` times one GEMM of a ViT-S/16 block's shape in both precisions on
the device (well under a second) and picks bf16 only where it is clearly faster. The probe's
figures go into the run record, and the chosen precision into the cache key and the
benchmark id, so a record always says what was used.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import torch

PRECISIONS = ("fp32", "bf16")
REQUESTABLE = (*PRECISIONS, "auto")
# bf16 must beat fp32 by this factor to be chosen: near 1 the two are equally good, and a
# margin keeps the choice from flipping between runs on the same machine.
BF16_MARGIN = 1.2
# the probe's GEMM: one image's tokens (197 for ViT-S/16 at 224) through a 384 -> 1536 MLP layer
_PROBE_SHAPE = (197, 384, 1536)
_PROBE_SECONDS = 0.05  # time spent per precision, at most about this (plus one call)


def _time_gemm(dtype: torch.dtype, device: torch.device) -> float:
    """GFLOP/s of ``x @ w`` at :data:`_PROBE_SHAPE` in ``dtype`` on ``device``."""
    m, k, n = _PROBE_SHAPE
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(m, k, generator=gen).to(device=device, dtype=dtype)
    # stored [n, k] and read transposed, as nn.Linear's weight: the layout a ViT's GEMMs run in (on an
    # AVX2 CPU, bf16 with a [k, n] operand takes a path ~8x slower than this one)
    w = torch.randn(n, k, generator=gen).to(device=device, dtype=dtype).t()
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    with torch.inference_mode():
        x @ w  # warm-up: kernel selection and allocation
        sync()
        calls, t0 = 0, time.perf_counter()
        while True:
            x @ w
            sync()
            calls += 1
            elapsed = time.perf_counter() - t0
            if elapsed >= _PROBE_SECONDS:
                break
    return 2 * m * k * n * calls / elapsed / 1e9


@functools.lru_cache(maxsize=None)
def _probe(device: str) -> dict[str, Any]:
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_bf16_supported():
        return {"device": device, "fp32_gflops": None, "bf16_gflops": None, "chosen": "fp32",
                "reason": "this CUDA device does not support bf16"}
    fp32 = _time_gemm(torch.float32, dev)
    bf16 = _time_gemm(torch.bfloat16, dev)
    chosen = "bf16" if bf16 >= BF16_MARGIN * fp32 else "fp32"
    cpu = f", CPU capability {torch.backends.cpu.get_cpu_capability()}" if dev.type == "cpu" else ""
    reason = (f"bf16 GEMM {bf16:.1f} GFLOP/s vs fp32 {fp32:.1f} ({bf16 / fp32:.2f}x; bf16 needs "
              f">= {BF16_MARGIN}x){cpu}")
    return {"device": device, "fp32_gflops": round(fp32, 2), "bf16_gflops": round(bf16, 2), "chosen": chosen,
            "reason": reason}


def resolve_precision(requested: str, device: str | torch.device = "cpu") -> tuple[str, dict[str, Any] | None]:
    """The precision to run and, for ``auto``, the probe behind the choice.

    Args:
        requested: ``fp32``, ``bf16`` or ``auto``.
        device: The backbone's device (the probe runs there, once per process and device).

    Returns:
        ``(precision, probe)``: ``probe`` is ``None`` unless ``requested`` is ``auto``; then it
        holds both precisions' GFLOP/s, the choice and a one-line reason.

    Raises:
        ValueError: an unknown precision.
    """
    if requested not in REQUESTABLE:
        raise ValueError(f"unknown precision '{requested}'; choose one of: {', '.join(REQUESTABLE)}")
    if requested != "auto":
        return requested, None
    dev = torch.device(device)
    key = dev.type if dev.index is None else f"{dev.type}:{dev.index}"
    probe = dict(_probe(key))
    return probe["chosen"], probe
