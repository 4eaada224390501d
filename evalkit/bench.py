"""``python -m evalkit bench {render,embed,loop,scale,pool} [key=value ...]``: speed figures measured side by side.

Each benchmark runs the variants it compares in one process, one after the other on the
same input, and prints their figures and the ratio between them, so a claim such as
"default MuJoCo scene settings are 5-20x slower on a CPU" can be checked on any machine.
Timings are wall-clock seconds on whatever else the machine is doing: run them on an idle
machine, and quote the machine with the figures.

- ``render``: an environment of a MuJoCo suite stepped with seeded random actions and
  rendered after every step, once with evalkit's render settings (shadows, reflections and
  multisampling off) and once with MuJoCo's default scene settings (shadows, reflections,
  4x multisampling; a model may ask for more, the Gymnasium-Robotics kitchen's XML for 8:
  ``offsamples=`` sets it); frames per second of the render calls, of step + render, the ratio,
  and whether the frames vary (all-black frames are a known trap of headless rendering).
- ``embed``: a backbone embedding the same seeded random images in fp32 and in bf16
  autocast, at batch 1 and at ``batch=``; images per second beside the matmul ceiling of the
  backbone's own GEMM shapes in that precision (:mod:`evalkit.gemm_ceiling`) and the fraction
  of it reached, the ratio, the cosine similarity between the fp32 and the
  bf16 embeddings (non-finite embeddings, e.g. from NaN weights, are an error, not a NaN cosine), a
  warning where bf16 is the slower one (a CPU without native bf16), and
  what ``precision=auto`` (the quick protocol's precision) picks on this machine and why.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, List, Optional

import numpy as np

from evalkit.errors import EvalkitError, NonFiniteError, UnknownNameError, ValueRangeError

USAGE = """usage: python -m evalkit bench <benchmark> [key=value ...]

benchmarks:
  render  frames/s of a MuJoCo suite's env, evalkit's render settings against MuJoCo's defaults:
          [suite=<name>,...] (default: every MuJoCo-rendered suite whose simulator is installed)
          [task=<name>] [camera=<name>] [frames=20]
          [width=224] [height=224] [offsamples=4 (of the defaults variant)] [backend=egl|osmesa] [seed=0]
  embed   images/s of a backbone in fp32 and bf16 at batch 1 and at batch=, beside the matmul ceiling of
          its own GEMM shapes, and the embeddings' cosine similarity:
          [backbone=random_vit_s16] [weights=random|<path>] [images=64] [batch=32] [batch1_images=8] [seed=0]
  loop    env-steps/s of closed-loop evaluation, an eai-vc/R3M-style loop against evalkit's rollouts
          (fp32 with 0, 1, 2 worker processes, and bf16): [suite=metaworld] [task=button-press-topdown]
          [camera=<name>] [backbone=random_vit_s16] [weights=random|<path>] [episodes=4] [steps=25]
          [workers=[0,1,2]] [backend=egl] [seed=0]
  scale   the wall time of every paper table for one backbone, projected from the per-core step + render rate
          of each suite and the embedding rate, both measured here: [suite=<name>,...] [backbone=random_vit_s16]
          [device=cpu|cuda] [embed_rate=<images/s measured elsewhere>] [workers=15] [frames=30] [batch=64]
  pool    env-steps/s of evalkit's rollout worker pool against Gymnasium's AsyncVectorEnv(shared_memory=True)
          over evalkit's Gymnasium envs, same envs, seeds, actions and process count (and one process per env,
          and in this process): [suite=metaworld] [task=button-press-topdown] [camera=<name>] [envs=10]
          [workers=2 (a divisor of envs)] [steps=50] [width=224] [height=224] [per_env=true] [local=true]
          [backend=egl] [seed=0]

Values are read as for run (Hydra's grammar): suite=a,b or suite=[a,b] is a list.

examples:
  python -m evalkit bench render suite=franka_kitchen frames=20
  python -m evalkit bench embed backbone=random_vit_s16 images=64
  python -m evalkit bench loop suite=metaworld task=button-press-topdown
  python -m evalkit bench pool suite=metaworld task=button-press-topdown workers=2 envs=10
"""

MUJOCO_DEFAULT_OFFSAMPLES = 4
"""``mjVisual.quality.offsamples`` when a model does not set it: MuJoCo's default multisampling."""


@dataclass
class RenderArgs:
    """``bench render``'s ``key=value`` arguments (read with ``run``'s grammar)."""

    suite: Optional[List[str]] = None  # None: every MuJoCo-rendered suite whose simulator is installed
    task: Optional[str] = None
    camera: Optional[str] = None
    frames: int = 20
    width: int = 224
    height: int = 224
    offsamples: int = MUJOCO_DEFAULT_OFFSAMPLES  # of the MuJoCo-defaults variant
    backend: str = "egl"
    seed: int = 0


@dataclass
class EmbedArgs:
    """``bench embed``'s ``key=value`` arguments (read with ``run``'s grammar)."""

    backbone: str = "random_vit_s16"
    weights: str = "random"
    images: int = 64
    batch: int = 32
    batch1_images: int = 8  # images embedded one at a time for the batch-1 figures
    seed: int = 0


def parse(benchmark: str, args: list[str]) -> RenderArgs | EmbedArgs:
    """The arguments of ``bench <benchmark>``, typed and range-checked.

    Raises:
        UnknownNameError: an unknown benchmark. UnknownKeyError / ValueRangeError / UsageError: a bad argument.
    """
    from evalkit.arguments import parse_key_values

    schemas = {"render": RenderArgs, "embed": EmbedArgs}
    if benchmark not in schemas:
        raise UnknownNameError("benchmark", benchmark, tuple(schemas))
    opts = parse_key_values(args, schemas[benchmark], f"bench {benchmark}")
    minimum = {"frames": 1, "width": 1, "height": 1, "offsamples": 0, "images": 1, "batch": 1, "batch1_images": 1,
               "seed": 0}
    for key, low in minimum.items():
        value = getattr(opts, key, None)
        if value is not None and value < low:
            raise ValueRangeError(key, value, f"an integer >= {low}")
    return opts


@dataclass
class RenderFigures:
    """One render variant's measurement."""

    label: str
    tag: str
    render_s: float
    step_s: float
    frames: int
    frame_std: float

    @property
    def render_fps(self) -> float:
        return self.frames / self.render_s

    @property
    def total_fps(self) -> float:
        return self.frames / (self.render_s + self.step_s)


def measure_render(suite: Any, task: str, camera: str, settings: Any, frames: int, seed: int,
                   label: str) -> RenderFigures:
    """One environment stepped with seeded random actions and rendered after every step (the first
    render, which builds the GL context, untimed): step and render seconds, frame variation."""
    env = suite.make_env(task, render=settings)
    try:
        spec = suite.task_spec(task)
        rng = np.random.default_rng(seed)
        env.reset(seed)
        env.render(camera)  # the first frame builds the GL context and uploads the model: not timed
        render_s = step_s = 0.0
        stds = []
        for _ in range(frames):
            action = rng.uniform(spec.action_low, spec.action_high, size=spec.action_dim).astype(np.float32)
            t0 = time.perf_counter()
            env.step(action)
            t1 = time.perf_counter()
            frame = env.render(camera)
            t2 = time.perf_counter()
            step_s += t1 - t0
            render_s += t2 - t1
            stds.append(float(np.asarray(frame, dtype=np.float32).std()))
        return RenderFigures(label, settings.tag(), render_s, step_s, frames, float(np.mean(stds)))
    finally:
        env.close()


def bench_render(args: list[str]) -> list[str]:
    """Measure render speed per suite: evalkit's settings against MuJoCo's defaults (``args``:
    :class:`RenderArgs` as ``key=value``)."""
    from evalkit.envs import get_suite_class, list_suites, make_suite
    from evalkit.render import RenderSettings, check_gl

    opts = parse("render", args)
    frames, width, height, seed = opts.frames, opts.width, opts.height, opts.seed
    fast = RenderSettings(width=width, height=height, backend=opts.backend)
    slow = RenderSettings(width=width, height=height, shadows=True, reflections=True,
                          offsamples=opts.offsamples, backend=fast.backend)
    check_gl(fast)  # selects the GL backend: before anything imports MuJoCo
    gl_suites = [s for s in list_suites() if get_suite_class(s).uses_gl]
    named = opts.suite is not None
    names = [str(n) for n in opts.suite] if named else gl_suites  # default: every one that can run here
    for name in names:
        if name not in gl_suites:
            raise UnknownNameError("MuJoCo-rendered suite", name, gl_suites)
    skipped, suites = [], []
    for name in names:
        suite = make_suite(name)
        try:
            suite.check_available()
        except EvalkitError as exc:
            if named:
                raise
            skipped.append(f"{name}: skipped ({exc})")
            continue
        suites.append(suite)
    if not suites:
        raise EvalkitError("bench render: no MuJoCo-rendered suite is installed; " + "; ".join(skipped))
    if len(suites) > 1 and (opts.task or opts.camera):
        raise EvalkitError("bench render: task= and camera= need a single suite=")
    lines = [f"render benchmark: {frames} frames per variant at {width}x{height}, GL backend {fast.backend}, "
             f"random actions (seed {seed}); frames/s of the render calls and of step + render", "",
             "| suite | task | camera | settings | render frames/s | step + render frames/s | frame std |",
             "|---|---|---|---|---|---|---|"]
    ratios = []
    for suite in suites:
        name = suite.name
        task = suite.check_task(opts.task) if opts.task else suite.tasks[0]
        camera = suite.check_camera(opts.camera) if opts.camera else suite.run_cameras()[0]
        pair = [measure_render(suite, task, camera, s, frames, seed, label)
                for s, label in ((fast, "evalkit"), (slow, "MuJoCo defaults"))]
        for f in pair:
            lines.append(f"| {name} | {task} | {camera} | {f.label} ({f.tag}) | {f.render_fps:.1f} | "
                         f"{f.total_fps:.1f} | {f.frame_std:.1f} |")
        ratios.append((name, pair[0].render_fps / pair[1].render_fps, pair[0].total_fps / pair[1].total_fps,
                       min(f.frame_std for f in pair)))
    lines += ["", *skipped]
    for name, r_render, r_total, std in ratios:
        flag = "" if std > 0 else " WARNING: constant frames (black-frame trap?)"
        lines.append(f"{name}: evalkit's settings render {r_render:.1f}x as many frames/s as MuJoCo's defaults "
                     f"({r_total:.1f}x with the simulation step){flag}")
    return lines


def bench_embed(args: list[str]) -> list[str]:
    """Measure a backbone's speed in fp32 and bf16 on the same images, and how close the two are
    (``args``: :class:`EmbedArgs` as ``key=value``)."""
    import torch

    from evalkit.backbones import create_backbone
    from evalkit.backbones.precision import resolve_precision

    opts = parse("embed", args)
    name, n, batch, seed = opts.backbone, opts.images, opts.batch, opts.seed
    model = create_backbone(name, weights=opts.weights, batch_size=batch)
    size = model.preprocessing.input_size
    images = torch.from_numpy(np.random.default_rng(seed).integers(0, 256, (n, 3, size, size), dtype=np.uint8))
    ones = min(n, opts.batch1_images)
    results, rates = {}, {}
    for precision in ("fp32", "bf16"):
        model.precision = precision
        rates[precision, batch], results[precision] = images_per_s(model, images, batch)  # the timed embeddings
        rates[precision, 1], _ = images_per_s(model, images[:ones], 1)
    for precision, out in results.items():  # NaN weights give NaN embeddings: a cosine of nan, not a figure
        bad = ~torch.isfinite(out.float())
        if bool(bad.any()):
            rows = int(bad.reshape(bad.shape[0], -1).any(dim=1).sum())
            raise NonFiniteError(f"bench embed: backbone {name} (weights {model.weights.source}) gives non-finite "
                                 f"embeddings in {precision}: {rows} of {n} images embed to NaN or inf values; "
                                 f"no figures printed (check the weights)")
    cos = torch.nn.functional.cosine_similarity(results["fp32"], results["bf16"], dim=1)
    lines = [f"embed benchmark: {name} ({model.arch}, weights {model.weights.source}), {n} seeded random "
             f"uint8 images at {size}x{size} (batch 1: {ones}), {torch.get_num_threads()} threads, "
             f"CPU capability {torch.backends.cpu.get_cpu_capability()}", "",
             *_ceiling_table(model, images, rates, batch), "",
             f"bf16 embeds {rates['bf16', batch] / rates['fp32', batch]:.2f}x as many images/s as fp32 at batch "
             f"{batch}; cosine similarity of the embeddings: min {cos.min().item():.6f}, mean {cos.mean().item():.6f}"]
    chosen, probe = resolve_precision("auto", "cpu")
    if rates["bf16", batch] < rates["fp32", batch]:
        lines.append(f"WARNING: bf16 is slower than fp32 on this CPU (capability "
                     f"{torch.backends.cpu.get_cpu_capability()}: no native bf16); run with precision=fp32")
    lines.append(f"precision=auto picks {chosen} here: {probe['reason']}")
    return lines


def images_per_s(model: Any, images: Any, batch: int) -> tuple[float, Any]:
    """Images/s of ``model.embed`` over ``images`` in chunks of ``batch`` (after one untimed chunk),
    and the embeddings of that timed pass."""
    model.batch_size = batch
    model.embed(images[:batch])  # warm-up: allocator and kernels, not timed
    t0 = time.perf_counter()
    out = model.embed(images)
    return len(images) / (time.perf_counter() - t0), out


def _ceiling_table(model: Any, images: Any, rates: dict[tuple[str, int], float], batch: int) -> list[str]:
    """Measured images/s beside the matmul ceiling of the backbone's own GEMM shapes
    (:mod:`evalkit.gemm_ceiling`), per precision, at batch 1 and at ``batch``."""
    from evalkit.gemm_ceiling import ceiling, gemm_calls

    lines = ["| precision | batch | images/s | GEMM ceiling images/s | fraction of the ceiling | "
             "achieved GFLOP/s | ceiling GFLOP/s |", "|---|---|---|---|---|---|---|"]
    for precision in ("fp32", "bf16"):
        model.precision = precision
        for b in sorted({1, batch}):
            model.batch_size = b
            calls = gemm_calls(model, images[:b])
            top = ceiling(calls, b, precision)
            rate = rates[precision, b]
            lines.append(f"| {precision} | {b} | {rate:.1f} | {top.images_per_s:.1f} | "
                         f"{rate / top.images_per_s:.0%} | {rate * top.flops / b / 1e9:.1f} | {top.gflops:.1f} |")
    model.batch_size = batch
    return lines + ["", "the ceiling: the forward pass's matrix products alone (mm, addmm, bmm, attention as its "
                        "two products, convolutions as im2col GEMMs), each distinct shape timed on random "
                        "operands and added up; everything else counted as free"]


def main(args: list[str]) -> int:
    """``python -m evalkit bench <benchmark> [key=value ...]``: print the figures.

    Raises:
        EvalkitError: an unknown benchmark or key, or a bad value (the CLI prints it as one line).
    """
    if not args or args[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    benchmark, rest = args[0], args[1:]
    if benchmark == "render":
        lines = bench_render(rest)
    elif benchmark == "embed":
        lines = bench_embed(rest)
    elif benchmark == "loop":
        from evalkit.bench_loop import bench_loop

        lines = bench_loop(rest)
    elif benchmark == "scale":
        from evalkit.bench_scale import bench_scale

        lines = bench_scale(rest)
    elif benchmark == "pool":
        from evalkit.bench_pool import bench_pool

        lines = bench_pool(rest)
    else:
        raise UnknownNameError("benchmark", benchmark, ("render", "embed", "loop", "scale", "pool"))
    print("\n".join(lines), flush=True)
    return 0
