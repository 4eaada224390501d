"""``python -m evalkit bench loop``: closed-loop evaluation speed, an eai-vc/R3M-style loop against
evalkit's rollouts, measured side by side in one run.

Every variant runs the same task, backbone, camera, episodes (seeds ``seed + j``) and number of
steps per episode, with the same randomly initialised CortexBench policy (BatchNorm + MLP,
3-frame history), and reports environment steps per second over the whole loop (resets,
simulation, rendering, preprocessing, embedding, policy):

- ``naive``: what the original harnesses do per step, one environment after another: render
  at 256x256 with MuJoCo's default scene settings (shadows, reflections, 4x multisampling),
  PIL ``Resize(256)`` + ``CenterCrop(224)`` + ``ToTensor`` + ``Normalize`` on the frame, a
  batch-1 fp32 forward, the policy on that one embedding.
- ``evalkit``: :class:`evalkit.rollout.Evaluator` at the ``paper`` protocol's render settings
  (256x256, shadows, reflections and multisampling off) and preprocessing (uint8 tensors,
  Resize + CenterCrop on the batch), all episodes stepped together and embedded in one batch
  per step: in fp32 with the environments in this process (``workers 0``) and in 1 and 2
  worker processes, and in bf16 autocast.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, List, Optional

from evalkit.errors import EvalkitError


@dataclass
class LoopArgs:
    """``bench loop``'s ``key=value`` arguments (read with ``run``'s grammar)."""

    suite: str = "metaworld"
    task: str = "button-press-topdown"
    camera: Optional[str] = None  # None: the suite's default camera
    backbone: str = "random_vit_s16"
    weights: str = "random"
    episodes: int = 4
    steps: int = 25
    workers: List[int] = field(default_factory=lambda: [0, 1, 2])  # the fp32 evalkit variants' worker counts
    backend: str = "egl"
    seed: int = 0


def _policy(suite: Any, task: str, embed_dim: int) -> Any:
    import torch

    from evalkit.policies.bc import BCPolicy, BCPolicyConfig

    spec = suite.task_spec(task)
    torch.manual_seed(0)
    return BCPolicy(embed_dim, spec.proprio_dim, spec.action_dim, BCPolicyConfig(history=3, fusion="flare")).eval()


def naive_loop(suite: Any, task: str, camera: str, model: Any, policy: Any, seeds: list[int], steps: int,
               backend: str) -> float:
    """The eai-vc/R3M-style loop; returns env-steps/s."""
    import torch
    from PIL import Image
    from torchvision import transforms

    from evalkit.render import RenderSettings

    env = suite.make_env(task, render=RenderSettings(width=256, height=256, shadows=True, reflections=True,
                                                    offsamples=4, backend=backend))
    pre = model.preprocessing  # the backbone's sizes (ViT-S/16: Resize(256) + CenterCrop(224)), done on PIL images
    pipeline = transforms.Compose([transforms.Resize(pre.resize or pre.input_size), transforms.CenterCrop(pre.input_size),
                                   transforms.ToTensor(), transforms.Normalize(pre.mean, pre.std)])
    k = policy.config.history
    done = 0
    t0 = time.perf_counter()
    try:
        for seed in seeds:
            env.reset(seed)
            history = None
            for _ in range(steps):
                x = pipeline(Image.fromarray(env.render(camera)))[None]
                with torch.inference_mode():
                    emb = model.forward_features(x).float()
                    history = emb[:, None].repeat(1, k, 1) if history is None else \
                        torch.cat([history[:, 1:], emb[:, None]], dim=1)
                    proprio = torch.from_numpy(env.proprio()[None]).float() if env.spec.proprio_dim else None
                    action = policy(history, proprio).numpy()[0]
                env.step(action)
                done += 1
    finally:
        env.close()
    return done / (time.perf_counter() - t0)


def evalkit_loop(suite: Any, task: str, camera: str, model: Any, policy: Any, seeds: list[int], steps: int,
                 backend: str, workers: int) -> tuple[float, dict[str, float]]:
    """evalkit's rollouts of the same episodes; returns env-steps/s and the time breakdown."""
    from evalkit.render import RenderSettings
    from evalkit.rollout import Evaluator

    evaluator = Evaluator(suite, task, camera, RenderSettings(width=256, height=256, backend=backend), model,
                          num_envs=len(seeds), num_workers=workers, progress=False, max_steps=steps)
    try:
        evaluator._pool(len(seeds))  # workers start (and import their simulator) before the clock does
        t0 = time.perf_counter()
        out = evaluator.evaluate(policy, seeds, stop_on_done=False)
        took = time.perf_counter() - t0
    finally:
        evaluator.close()
    return sum(ep["steps"] for ep in out["episodes"]) / took, evaluator.times.as_dict()


def bench_loop(args: list[str]) -> list[str]:
    """Measure the loops (``args``: :class:`LoopArgs` as ``key=value``); the lines to print."""
    import torch

    from evalkit.arguments import parse_key_values
    from evalkit.backbones import create_backbone
    from evalkit.envs import make_suite
    from evalkit.errors import ValueRangeError
    from evalkit.render import RenderSettings, check_gl

    opts = parse_key_values(args, LoopArgs, "bench loop")
    for key, low in (("episodes", 1), ("steps", 1), ("seed", 0)):
        if getattr(opts, key) < low:
            raise ValueRangeError(key, getattr(opts, key), f"an integer >= {low}")
    if not opts.workers or any(w < 0 for w in opts.workers):
        raise ValueRangeError("workers", opts.workers, "integers >= 0")
    check_gl(RenderSettings(backend=opts.backend))
    suite = make_suite(opts.suite)
    if not suite.uses_gl:
        raise EvalkitError(f"bench loop: suite {opts.suite} renders with its own renderer; name a MuJoCo suite")
    suite.check_available()
    task = suite.check_task(opts.task)
    camera = suite.check_camera(opts.camera) if opts.camera else suite.default_camera
    model = create_backbone(opts.backbone, weights=opts.weights, precision="fp32")  # paper: fp32, 256 -> 224
    size = model.preprocessing.input_size
    embed_dim = int(model.embed(torch.zeros(1, 3, size, size, dtype=torch.uint8)).shape[1])
    policy = _policy(suite, task, embed_dim)
    seeds = [opts.seed + j for j in range(opts.episodes)]
    rows = [("naive (eai-vc/R3M style: 1 env, MuJoCo default scene, PIL, batch 1)", "fp32", "-",
             naive_loop(suite, task, camera, model, policy, seeds, opts.steps, opts.backend), None)]
    for workers in opts.workers:
        rate, times = evalkit_loop(suite, task, camera, model, policy, seeds, opts.steps, opts.backend, workers)
        rows.append(("evalkit", "fp32", str(workers), rate, times))
    model.precision = "bf16"
    rate, times = evalkit_loop(suite, task, camera, model, policy, seeds, opts.steps, opts.backend, opts.workers[-1])
    rows.append(("evalkit", "bf16", str(opts.workers[-1]), rate, times))
    base = rows[0][3]
    lines = [f"loop benchmark: {opts.suite}/{task}, camera {camera}, {opts.backbone} (weights {opts.weights}), "
             f"{opts.episodes} episodes x {opts.steps} steps, {torch.get_num_threads()} torch threads", "",
             "| loop | precision | workers | env-steps/s | x naive | seconds: sim / render / embed / policy / wait |",
             "|---|---|---|---|---|---|"]
    for name, precision, workers, rate, times in rows:
        split = ("-" if times is None else
                 " / ".join(f"{times[k]:.1f}" for k in ("sim", "render", "embed", "policy", "wait")))
        lines.append(f"| {name} | {precision} | {workers} | {rate:.2f} | {rate / base:.2f} | {split} |")
    by_workers = {int(r[2]): r[3] for r in rows[1:-1]}
    if 1 in by_workers and 2 in by_workers:
        lines += ["", f"fp32: 2 workers step {by_workers[2] / by_workers[1]:.2f}x as many env-steps/s as 1 worker"]
    lines.append(f"evalkit fp32 (best) / naive: {max(by_workers.values()) / base:.2f}x; "
                 f"bf16 / naive: {rows[-1][3] / base:.2f}x")
    return lines
