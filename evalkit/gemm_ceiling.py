"""The matmul ceiling of a backbone on this machine: how fast its own GEMMs alone can run.

:func:`gemm_calls` records every matrix product of one forward pass (``mm``, ``addmm``, ``bmm``,
``baddbmm``; a fused attention as its two batched products, ``Q K^T`` and ``A V``; a convolution
as the GEMM of its im2col form) with a :class:`torch.utils._python_dispatch.TorchDispatchMode`.
:func:`ceiling` times each distinct shape alone, on random operands in the precision asked,
and adds the times up: the forward's time if everything but its matrix products were free.
``bench embed`` divides the measured images/s by that ceiling (issue: embedding "near the
matmul ceiling").
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from evalkit.backbones.precision import DTYPES

MIN_SECONDS = 0.05
"""Each distinct shape is timed over at least this long (or one call, if a call takes longer)."""
SLICE_SECONDS = 0.3
"""A shape whose one call would take longer (bf16 emulated on an AVX2 CPU) is timed on a slice of
its rows and scaled up by the row count: GEMM time grows linearly with the rows at these sizes."""


@dataclass(frozen=True)
class Gemm:
    """``batch`` independent ``[m, k] @ [k, n]`` products."""

    batch: int
    m: int
    k: int
    n: int

    @property
    def flops(self) -> int:
        return 2 * self.batch * self.m * self.k * self.n


def _shape(t: Any) -> tuple[int, ...]:
    return tuple(int(s) for s in t.shape)


class _Recorder(TorchDispatchMode):
    def __init__(self) -> None:
        super().__init__()
        self.calls: list[Gemm] = []

    def __torch_dispatch__(self, func: Any, types: Any, args: tuple = (), kwargs: dict | None = None) -> Any:
        name = func.overloadpacket.__name__
        out = func(*args, **(kwargs or {}))
        if name == "linear":  # x [..., k] @ w [n, k]^T (inference mode does not decompose it)
            x, w = _shape(args[0]), _shape(args[1])
            self.calls.append(Gemm(1, _prod(x[:-1]), x[-1], w[0]))
        elif name in ("mm", "addmm"):
            a, b = (args[0], args[1]) if name == "mm" else (args[1], args[2])
            (m, k), n = _shape(a), _shape(b)[1]
            self.calls.append(Gemm(1, m, k, n))
        elif name in ("bmm", "baddbmm", "matmul"):
            a, b = (args[0], args[1]) if name != "baddbmm" else (args[1], args[2])
            sa, sb = _shape(a), _shape(b)
            if len(sb) == 2:  # [..., m, k] @ [k, n]: one product of all the rows
                self.calls.append(Gemm(1, _prod(sa[:-1]), sa[-1], sb[1]))
            else:
                self.calls.append(Gemm(_prod(_shape(out)[:-2]), sa[-2], sa[-1], sb[-1]))
        elif "scaled_dot_product" in name:  # q, k, v: [B, H, N, d]
            q, key, v = _shape(args[0]), _shape(args[1]), _shape(args[2])
            bh = _prod(q[:-2])
            self.calls += [Gemm(bh, q[-2], q[-1], key[-2]), Gemm(bh, q[-2], key[-2], v[-1])]
        elif name in ("conv2d", "conv1d", "conv3d", "convolution"):  # im2col GEMM
            w, o = _shape(args[1]), _shape(out)
            groups = int(args[8] if name == "convolution" else (args[6] if len(args) > 6 else 1))
            self.calls.append(Gemm(groups, o[0] * _prod(o[2:]), w[1] * _prod(w[2:]), w[0] // groups))
        return out


def _prod(xs: Any) -> int:
    p = 1
    for x in xs:
        p *= int(x)
    return p


def gemm_calls(model: Any, images: torch.Tensor) -> list[Gemm]:
    """The matrix products of ``model.embed(images)`` (one forward pass of ``len(images)`` images)."""
    rec = _Recorder()
    with rec:
        model.embed(images)
    return rec.calls


def _time(g: Gemm, dtype: torch.dtype, device: torch.device) -> float:
    """Seconds of one ``g`` in ``dtype`` on ``device``: the faster of its two operand layouts.

    The right operand is either stored ``[k, n]`` or, as an ``nn.Linear`` weight or ``K`` in
    ``Q K^T``, stored ``[n, k]`` and read transposed. CPU kernels differ by up to ~8x between the
    two (bf16 emulated on AVX2 runs only the transposed one through oneDNN), and a ceiling is the
    best the machine does.
    """
    return min(_time_layout(g, dtype, device, transposed) for transposed in (False, True))


def _time_layout(g: Gemm, dtype: torch.dtype, device: torch.device, transposed: bool) -> float:
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    gen = torch.Generator().manual_seed(0)

    def operands(rows: int) -> tuple[torch.Tensor, torch.Tensor]:
        a = torch.randn(g.batch, rows, g.k, generator=gen).to(device=device, dtype=dtype)
        if transposed:
            b = torch.randn(g.batch, g.n, g.k, generator=gen).to(device=device, dtype=dtype).transpose(1, 2)
        else:
            b = torch.randn(g.batch, g.k, g.n, generator=gen).to(device=device, dtype=dtype)
        return (a[0], b[0]) if g.batch == 1 else (a, b)

    def rows_of(a: torch.Tensor) -> int:
        return a.shape[-2]

    with torch.inference_mode():
        a, b = operands(min(g.m, 64))  # a small probe: is a full call affordable?
        torch.matmul(a, b)
        sync()
        t0 = time.perf_counter()
        torch.matmul(a, b)
        sync()
        per_row = (time.perf_counter() - t0) / rows_of(a)
        rows = g.m if per_row * g.m <= SLICE_SECONDS else max(64, int(SLICE_SECONDS / max(per_row, 1e-12)))
        a, b = operands(min(rows, g.m))
        torch.matmul(a, b)  # warm-up at the timed shape
        sync()
        calls, t0 = 0, time.perf_counter()
        while True:
            torch.matmul(a, b)
            sync()
            calls += 1
            elapsed = time.perf_counter() - t0
            if elapsed >= MIN_SECONDS:
                break
    return elapsed / calls * g.m / rows_of(a)


@dataclass
class Ceiling:
    """The matmul ceiling of one forward pass.

    Attributes:
        images: Images in the forward pass.
        seconds: Time of its matrix products alone.
        flops: Their floating-point operations (a multiply-add counts 2).
        shapes: Distinct shapes timed.
        sliced: Shapes timed on a slice of their rows (see :data:`SLICE_SECONDS`).
    """

    images: int
    seconds: float
    flops: int
    shapes: int
    sliced: int

    @property
    def images_per_s(self) -> float:
        return self.images / self.seconds

    @property
    def gflops(self) -> float:
        return self.flops / self.seconds / 1e9


def ceiling(calls: list[Gemm], images: int, precision: str, device: str | torch.device = "cpu") -> Ceiling:
    """Time every distinct shape of ``calls`` in ``precision`` (``fp32``/``bf16``) and add them up."""
    dtype = DTYPES[precision]
    dev = torch.device(device)
    counts = Counter(calls)
    seconds, sliced = 0.0, 0
    for g, c in counts.items():
        t = _time(g, dtype, dev)
        seconds += c * t
        sliced += int(t > SLICE_SECONDS)
    return Ceiling(images, seconds, sum(g.flops for g in calls), len(counts), sliced)
