"""``precision=auto``: bf16 only where a short probe shows it is faster than fp32 here.

bf16 autocast is fast on CUDA and on CPUs with native bf16 (AMX, AVX512-BF16). On a CPU
with AVX2 only, PyTorch emulates it and a ViT runs several times *slower* than in fp32.
:func:`resolve_precision` times one GEMM of a ViT-S/16 block's shape in both precisions on
the device (about 0.15 s: the best of interleaved trials, on a CPU on one thread timed by its CPU
time, so that load from other processes does not sway it) and picks bf16 only where it is
clearly faster. The probe's figures go into the run record, and the chosen precision into the
cache key, the cell's record name and the benchmark id, so a record always says what was used.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import torch

PRECISIONS = ("fp32", "bf16")
DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}
"""The torch dtype of each precision."""
REQUESTABLE = (*PRECISIONS, "auto")
# bf16 must beat fp32 by this factor to be chosen: near 1 the two are equally good, and a
# margin keeps the choice from flipping between runs on the same machine.
BF16_MARGIN = 1.2
# the probe's GEMM: one image's tokens (197 for ViT-S/16 at 224) through a 384 -> 1536 MLP layer
_PROBE_SHAPE = (197, 384, 1536)
# The two precisions are timed in alternating short trials and each keeps its best trial. Another
# process on the same cores only ever slows a trial down, so the best of several interleaved trials
# is near the unloaded rate of both: one 50 ms timing per precision flipped the choice (2.2x -> 1.07x)
# when the other core's work landed in the bf16 half. On a CPU the trials are timed in this thread's
# CPU time (see _time_gemms).
_PROBE_TRIALS = 8
_TRIAL_SECONDS = 0.006  # per trial and precision, at least one call: ~0.15 s in all
# Where one call takes long (emulated bf16 on an AVX2 CPU: ~0.2 s, and ~100x slower than fp32),
# the rounds stop after this long, and after at least two of them.
_PROBE_BUDGET_S = 0.5


def _operands(dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    m, k, n = _PROBE_SHAPE
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(m, k, generator=gen).to(device=device, dtype=dtype)
    # stored [n, k] and read transposed, as nn.Linear's weight: the layout a ViT's GEMMs run in (on an
    # AVX2 CPU, bf16 with a [k, n] operand takes a path ~8x slower than this one)
    w = torch.randn(n, k, generator=gen).to(device=device, dtype=dtype).t()
    return x, w


def _trial(x: torch.Tensor, w: torch.Tensor, sync: Any, clock: Any) -> float:
    """GFLOP/s of ``x @ w`` over calls for about :data:`_TRIAL_SECONDS` of ``clock`` (at least one call)."""
    m, k = x.shape
    n = w.shape[1]
    calls, t0 = 0, clock()
    while True:
        x @ w
        sync()
        calls += 1
        elapsed = clock() - t0
        if elapsed >= _TRIAL_SECONDS:
            return 2 * m * k * n * calls / elapsed / 1e9


def _time_gemms(device: torch.device) -> dict[str, float]:
    """Best GFLOP/s of the probe GEMM per precision, from interleaved trials on ``device``.

    On a CPU the GEMMs run on this thread alone and are timed by its CPU time
    (``time.thread_time``), which time spent waiting for a core does not enter: on 2 cores shared
    with 3 other busy processes the wall-clock rates swayed so far that the choice flipped. The
    ratio of the two precisions per core is what the choice needs. On CUDA, wall time.
    """
    on_cpu = device.type == "cpu"
    sync = (lambda: None) if on_cpu else torch.cuda.synchronize
    clock = time.thread_time if on_cpu else time.perf_counter
    best = dict.fromkeys(DTYPES, 0.0)
    threads = torch.get_num_threads()
    if on_cpu:
        torch.set_num_threads(1)
    try:
        with torch.inference_mode():
            operands = {name: _operands(dt, device) for name, dt in DTYPES.items()}
            for x, w in operands.values():
                x @ w  # warm-up: kernel selection and allocation
            sync()
            t0 = time.perf_counter()
            for round_ in range(_PROBE_TRIALS):
                for name, (x, w) in operands.items():
                    best[name] = max(best[name], _trial(x, w, sync, clock))
                if round_ >= 1 and time.perf_counter() - t0 > _PROBE_BUDGET_S:
                    break
    finally:
        if on_cpu:
            torch.set_num_threads(threads)
    return best


@functools.lru_cache(maxsize=None)
def _probe(device: str) -> dict[str, Any]:
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_bf16_supported():
        return {"device": device, "fp32_gflops": None, "bf16_gflops": None, "chosen": "fp32",
                "reason": "this CUDA device does not support bf16"}
    rates = _time_gemms(dev)
    fp32, bf16 = rates["fp32"], rates["bf16"]
    chosen = "bf16" if bf16 >= BF16_MARGIN * fp32 else "fp32"
    cpu = f", CPU capability {torch.backends.cpu.get_cpu_capability()}" if dev.type == "cpu" else ""
    where = " on one thread" if dev.type == "cpu" else ""
    reason = (f"bf16 GEMM {bf16:.1f} GFLOP/s vs fp32 {fp32:.1f}{where} ({bf16 / fp32:.2f}x; bf16 needs "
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
