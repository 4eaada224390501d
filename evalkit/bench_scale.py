"""``python -m evalkit bench scale``: the wall time of every paper table for one backbone, projected
from rates measured here.

Frames are counted from the protocols themselves (``paper``, every task, the protocol's cameras
and seed list, the evaluations its training plan makes, episodes x horizon: an upper bound where
episodes end early on ``done``), plus the demo frames (rendered and embedded once per task and
camera; seeds reuse them). Two rates are measured in this process, side by side:

- step + render frames per second of one environment on **one core** (the process pinned to a
  core, Mesa's llvmpipe to one thread; on a GPU-rendering machine the GPU renders), per suite,
  with evalkit's render settings at the protocol's render size;
- the backbone's embedding rate on ``device=`` at the rollout batch (``embed_rate=`` gives a
  rate measured elsewhere instead, e.g. ``bench embed`` on a GPU machine).

The projection for ``workers`` rollout processes: rendering ``frames / (workers x per-core
rate)``, embedding ``frames / embed rate``; the table shows both and their sum (the rollout loop
steps, renders, then embeds: without overlap between cells) and their maximum (cells run
concurrently, so rendering of one overlaps embedding of another). Training the BC policy and
the simulator-free parts are not counted.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, List, Optional

import numpy as np

from evalkit.errors import EvalkitError, ValueRangeError


@dataclass
class ScaleArgs:
    """``bench scale``'s ``key=value`` arguments."""

    suite: Optional[List[str]] = None  # None: every installed suite
    backbone: str = "random_vit_s16"
    device: str = "cpu"
    embed_rate: Optional[float] = None  # images/s measured elsewhere; None: measure on device=
    workers: int = 15
    frames: int = 30  # frames per suite for the per-core rate
    batch: int = 64
    backend: str = "egl"


@dataclass
class SuiteLoad:
    """The frames of one suite's paper tables for one backbone."""

    suite: str
    rollout_frames: int
    demo_frames: int
    cells: int


def paper_load(name: str) -> SuiteLoad:
    """Count the frames of suite ``name``'s paper tables from its resolved ``paper`` protocols."""
    from evalkit.arguments import compose_config
    from evalkit.config import resolve_protocol
    from evalkit.envs import make_suite

    cfg = compose_config(["backbone=random_vit_s16", f"suite={name}", "protocol=paper"])
    suite = make_suite(name)
    cameras = len(list(suite.run_cameras()))
    rollout = demo = cells = 0
    for task in suite.tasks:
        p = resolve_protocol(cfg.protocol, cfg.suite, [], task=task)
        horizon = suite.task_spec(task).horizon
        plan = p.train.plan(p.demos * horizon)
        rollout += cameras * len(p.seeds) * len(plan.evaluations) * p.eval.episodes * horizon
        demo += cameras * p.demos * horizon
        cells += cameras * len(p.seeds)
    return SuiteLoad(name, rollout, demo, cells)


def per_core_rate(suite: Any, frames: int, render: Any, seed: int = 0) -> float:
    """Step + render frames/s of one environment of ``suite``'s first task (``bench render``'s
    measurement, :func:`evalkit.bench.measure_render`), this process pinned to one core."""
    from evalkit.bench import measure_render

    before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if before:
        os.sched_setaffinity(0, {min(before)})
    try:
        return measure_render(suite, suite.tasks[0], suite.run_cameras()[0], render, frames, seed, "").total_fps
    finally:
        if before:
            os.sched_setaffinity(0, before)


def embed_rate(backbone_name: str, device: str, batch: int) -> float:
    """Images/s of ``backbone_name`` (random weights) on ``device`` at ``batch``, as ``bench embed``
    measures it (:func:`evalkit.bench.images_per_s`: after a warm-up batch)."""
    import torch

    from evalkit.backbones import create_backbone
    from evalkit.bench import images_per_s

    model = create_backbone(backbone_name, weights="random", batch_size=batch, device=device)
    size = model.preprocessing.input_size
    images = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (2 * batch, 3, size, size), dtype=np.uint8))
    return images_per_s(model, images, batch)[0]


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.2f} h"


def bench_scale(args: list[str]) -> list[str]:
    """The projection (``args``: :class:`ScaleArgs` as ``key=value``)."""
    from evalkit.arguments import parse_key_values
    from evalkit.envs import list_suites, make_suite
    from evalkit.render import RenderSettings, check_gl

    opts = parse_key_values(args, ScaleArgs, "bench scale")
    for key in ("workers", "frames", "batch"):
        if getattr(opts, key) < 1:
            raise ValueRangeError(key, getattr(opts, key), "an integer >= 1")
    os.environ.setdefault("LP_NUM_THREADS", "1")  # Mesa's llvmpipe: one thread per process (read at GL start)
    render = RenderSettings(width=224, height=224, backend=opts.backend)
    check_gl(render)
    names = [str(n) for n in opts.suite] if opts.suite else list_suites()
    rate = opts.embed_rate or embed_rate(opts.backbone, opts.device, opts.batch)
    where = f"given (embed_rate={opts.embed_rate:g})" if opts.embed_rate else f"measured on {opts.device}"
    lines = [f"scale: one backbone ({opts.backbone}) over every paper table, {opts.workers} rollout workers, "
             f"embedding {rate:.1f} images/s ({where}, batch {opts.batch}); per-core step + render at 224x224 with "
             f"evalkit's render settings, {opts.frames} frames per suite", "",
             "| suite | cells | rollout frames | demo frames | step + render frames/s per core | render | embed | "
             "sum | max |", "|---|---|---|---|---|---|---|---|---|"]
    totals = np.zeros(4)
    skipped = []
    for name in names:
        suite = make_suite(name)
        try:
            suite.check_available()
        except EvalkitError as exc:
            skipped.append(f"{name}: skipped ({exc})")
            continue
        load = paper_load(name)
        core = per_core_rate(suite, opts.frames, render)
        frames = load.rollout_frames + load.demo_frames
        t_render, t_embed = frames / (opts.workers * core), frames / rate
        totals += (t_render, t_embed, t_render + t_embed, max(t_render, t_embed))
        lines.append(f"| {name} | {load.cells} | {load.rollout_frames:,} | {load.demo_frames:,} | {core:.1f} | "
                     f"{_hours(t_render)} | {_hours(t_embed)} | {_hours(t_render + t_embed)} | "
                     f"{_hours(max(t_render, t_embed))} |")
    lines.append(f"| all | | | | | {_hours(totals[0])} | {_hours(totals[1])} | {_hours(totals[2])} | "
                 f"{_hours(max(totals[0], totals[1]))} |")
    bound = "rendering" if totals[0] > totals[1] else "embedding"
    lines += ["", *skipped, f"bound: {bound} ({_hours(max(totals[0], totals[1]))} of the overlapped projection); "
              "BC training and demo recording are not counted"]
    return lines
