"""``python -m evalkit pretrain method=tobo|mae|siammae pretrain=<preset> data=<source> out=<dir> [pretrain.<key>=...]``.

Keys are read with ``run``'s grammar (Hydra's override parser). A preset (``conf/pretrain/*.yaml``:
``paper_vits16``, ``cpu_tiny``) sets :class:`~evalkit.pretrain.train.PretrainConfig` values;
``pretrain.<field>=`` overrides any of them. ``data=`` is a folder of videos, a folder of frame
sequences, or ``suite:<suite>[:<task>]``: frames rendered here from the suite's expert and
perturbed-expert episodes (seeds of their own, so no demo or evaluation episode is seen).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from dataclasses import dataclass, fields
from importlib import resources
from typing import Any, Optional

import numpy as np

from evalkit.errors import EvalkitError, UnknownNameError, UsageError

log = logging.getLogger(__name__)

PRETRAIN_SEED_BASE = 2_000_000
"""Reset seeds of the suite episodes rendered for pretraining: above the demos' (1,000,000 + i) and
the evaluations' (below 1,000,000), so pretraining never sees a demo or an evaluation start."""

USAGE = """usage: python -m evalkit pretrain method=tobo|mae|siammae pretrain=cpu_tiny|paper_vits16 data=<source> out=<dir> [key=value ...]

Pretrain a ViT with ToBo, MAE or SiamMAE (one encoder and decoder implementation) and write
checkpoints in the MAE-family layout ({'model', 'optimizer', 'epoch', 'scaler', 'args'}) under
out=: checkpoint-last.pth (every epoch end and at the stop) and checkpoint-<epoch>.pth. A
rerun with the same out= resumes (pretrain.resume=never starts over). The checkpoint loads with
run backbone=<method>_vit_t16|<method> backbone.weights=<file>.

required:
  method=tobo|mae|siammae   data=<source>   out=<dir>
data:
  <folder>                  videos (mp4, webm, mkv, avi, mov; any nesting) or <video>/<frame>.jpg|png folders
  suite:<suite>[:<task>]    frames rendered here from the suite's expert (half perturbed) at its camera
keys:
  pretrain=cpu_tiny|paper_vits16   the preset (default cpu_tiny)
  pretrain.steps=<N>        stop after N optimiser steps in all (smoke checks, tests)
  pretrain.<field>=<value>  any field: mask_ratio, batch_size, epochs, blr, warmup_epochs, gap_min, gap_max,
                            crop_scale, aux_weight, loss=mse|cosine, decoder_depth, size=t16|s16|b16,
                            input_size, device=cpu|cuda, precision=auto|bf16|fp32, loader_workers, seed, resume
  ablations (pretrain.)    mask_ratio, num_bottleneck=1|2|4|8, gap_max=48|96|144, temporal_difference=false,
                            reference_frames=4 (reference_encoding=joint|separate), aux_weight=0
several GPUs: torchrun --nproc_per_node=<n> -m evalkit pretrain ...
Slurm:        ... launcher=slurm launcher.nodes=<n> launcher.gpus=<per node> [launcher.partition= launcher.cpus=
              launcher.time_min= launcher.mem_gb= launcher.account= launcher.qos= launcher.constraint=
              launcher.setup=[...] launcher.wait=true]: one job, a DDP rank per GPU, requeued and resumed on
              preemption or time-out; launcher=submitit_local runs the same job here (launcher.tasks=<ranks>)

example:
  python -m evalkit pretrain method=tobo pretrain=cpu_tiny data=suite:metaworld out=runs/tobo_tiny pretrain.steps=200
"""


@dataclass
class PretrainArgs:
    """The top-level keys of ``evalkit pretrain``."""

    method: Optional[str] = None
    pretrain: str = "cpu_tiny"
    data: Optional[str] = None
    out: Optional[str] = None


def presets() -> list[str]:
    """The presets: ``conf/pretrain/*.yaml``, listed as every config group's files are."""
    from evalkit.arguments import choices

    return choices("pretrain")


def build_config(args: list[str]) -> Any:
    """The :class:`PretrainConfig` of the command line: defaults, preset, top-level keys, ``pretrain.*``."""
    import yaml
    from omegaconf import OmegaConf

    from evalkit.arguments import parse_key_values
    from evalkit.pretrain.models import METHODS, check_ablations
    from evalkit.pretrain.train import PretrainConfig

    top = [a for a in args if not a.startswith("pretrain.")]
    rest = [a[len("pretrain."):] for a in args if a.startswith("pretrain.")]
    opts = parse_key_values(top, PretrainArgs, "pretrain")
    missing = [k for k in ("method", "data", "out") if not getattr(opts, k)]
    if missing:
        raise UsageError(f"pretrain needs {', '.join(f'{k}=' for k in missing)}; e.g. python -m evalkit pretrain "
                         f"method=tobo pretrain=cpu_tiny data=suite:metaworld out=runs/tobo_tiny")
    if opts.method not in METHODS:
        raise UnknownNameError("method", opts.method, METHODS)
    if opts.pretrain not in presets():
        raise UnknownNameError("pretrain preset", opts.pretrain, presets())
    preset = yaml.safe_load(resources.files("evalkit.conf").joinpath("pretrain", f"{opts.pretrain}.yaml").read_text())
    known = {f.name for f in fields(PretrainConfig)}
    if set(preset) - known:
        raise EvalkitError(f"preset {opts.pretrain}: unknown fields {sorted(set(preset) - known)}")
    overrides = parse_key_values(rest, PretrainConfig, "pretrain") if rest else None
    given = {a.split("=", 1)[0] for a in rest}
    merged = {**preset, "method": opts.method, "data": opts.data, "out": opts.out,
              **({k: getattr(overrides, k) for k in given} if overrides else {})}
    cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(PretrainConfig), merged))
    cfg.betas, cfg.crop_scale = tuple(cfg.betas), tuple(cfg.crop_scale)
    check_ablations(cfg)
    cfg.notes = {"preset": opts.pretrain, "decoder": "one self-attention decoder for every path",
                 "loss": {"mse": "MSE on per-patch normalised pixels (released code)",
                          "cosine": "1 - cosine similarity per patch (paper's words)"}[cfg.loss]}
    cfg.notes.update(ablation_notes(cfg))
    return cfg


def ablation_notes(cfg: Any) -> dict[str, str]:
    """What each ablation set away from the paper's ToBo means here, for the checkpoint's ``args.notes``."""
    notes = {}
    if cfg.num_bottleneck > 1:
        notes["bottleneck"] = f"the CLS token and {cfg.num_bottleneck - 1} register token(s) (reg_token)"
    if cfg.reference_frames > 1:
        how = ("one sequence, one bottleneck" if cfg.reference_encoding == "joint"
               else "each frame alone, one bottleneck per frame")
        notes["references"] = f"{cfg.reference_frames} frames evenly spaced before the target; {how}"
    if not cfg.temporal_difference:
        notes["temporal_difference"] = "none: the target frame is its own reference"
    return notes


def suite_clips(spec: str, episodes: int, camera: str | None, input_size: int) -> tuple[Any, list[np.ndarray], float]:
    """``suite:<suite>[:<task>]``: per task, ``episodes`` expert episodes from their own reset seeds (every
    second one with execution noise 0.1, a perturbed expert), rendered at the suite's camera through the
    zoo's preprocessing geometry (render at 224, resize to ``input_size * 8 / 7``, centre crop)."""
    import torch

    from evalkit.backbones.base import Preprocessing
    from evalkit.demos import record_episode, render_episode
    from evalkit.envs import make_suite
    from evalkit.render import RenderSettings

    parts = spec.split(":")
    if len(parts) not in (2, 3) or not parts[1]:
        raise UsageError(f"data={spec}: write suite:<suite> or suite:<suite>:<task>")
    suite = make_suite(parts[1])
    suite.check_available()
    tasks = [suite.check_task(parts[2])] if len(parts) == 3 else list(suite.tasks)
    cam = suite.check_camera(camera) if camera else suite.default_camera
    # the zoo's geometry (resize by 256/224, centre crop) in pixel units: what the backbone sees of a 224 render
    geometry = Preprocessing(input_size=input_size, resize=int(round(input_size * 8 / 7)), mean=(0.0, 0.0, 0.0),
                             std=(1.0, 1.0, 1.0), scale=1.0)
    clips, fps = [], None
    for task in tasks:
        env = suite.make_env(task, render=RenderSettings(width=224, height=224))
        expert = suite.make_expert(task)
        try:
            fps = fps or 1.0 / env.dt
            for i in range(episodes):
                ep = record_episode(suite, env, expert, task, PRETRAIN_SEED_BASE + i, noise=0.1 if i % 2 else 0.0)
                frames = geometry(torch.from_numpy(render_episode(env, ep, cam)).permute(0, 3, 1, 2))
                clips.append(frames.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy())
        finally:
            env.close()
        log.info("pretrain data: %s/%s: %d episodes rendered at %s", suite.name, task, episodes, cam)
    return suite, clips, float(fps)


class IndexedPairs:
    """A frame-pair dataset whose items also carry their index (the masking noise is seeded by it)."""

    def __init__(self, pairs: Any):
        self.pairs = pairs

    def __len__(self) -> int:
        return len(self.pairs)

    def set_epoch(self, epoch: int) -> None:
        self.pairs.set_epoch(epoch)

    def __getitem__(self, i: int) -> dict[str, Any]:
        import torch

        return {**self.pairs[i], "index": torch.tensor(i)}


def make_dataset(cfg: Any) -> Any:
    """The frame pairs of ``cfg.data`` with the shared crop and flip and repeated sampling."""
    from evalkit.pretrain.data import ArraySource, FramePairs, parse_source

    if cfg.data.startswith("suite:"):
        _, clips, fps = suite_clips(cfg.data, cfg.suite_episodes, cfg.suite_camera, cfg.input_size)
        source = ArraySource(clips, fps=fps)
    else:
        source = parse_source(cfg.data)
    pairs = FramePairs(source, cfg.input_size, repeats=cfg.repeats, gap_min=cfg.gap_min, gap_max=cfg.gap_max,
                       scale=tuple(cfg.crop_scale), seed=cfg.seed, epoch_length=cfg.epoch_length,
                       reference_frames=cfg.reference_frames, temporal_difference=cfg.temporal_difference)
    return IndexedPairs(pairs)


@contextlib.contextmanager
def _log_to_stdout() -> Any:
    """evalkit's progress lines (data, steps, checkpoints) on stdout while the command runs."""
    root = logging.getLogger("evalkit")
    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter(logging.Formatter("[%(asctime)s] %(message)s", "%H:%M:%S"))
    level = root.level
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    try:
        yield
    finally:
        root.removeHandler(handler)
        root.setLevel(level)


def main(args: list[str]) -> int:
    """``python -m evalkit pretrain ...``."""
    from evalkit.pretrain.launch import split_launcher, submit
    from evalkit.pretrain.train import load_checkpoint, pretrain

    if not args or args[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    args, launch = split_launcher(args)
    if launch:
        return submit(args, launch)
    cfg = build_config(args)
    with _log_to_stdout():
        dataset = make_dataset(cfg)
        source = dataset.pairs.source
        if getattr(source, "skipped_count", 0):
            print(f"pretrain data: {source.describe()}", flush=True)
        last = pretrain(cfg, dataset)
    if int(os.environ.get("RANK", "0")) != 0:  # one summary per run: rank 0's (torchrun, Slurm)
        return 0
    ckpt = load_checkpoint(last)
    flops, rate = ckpt.get("flops_per_step"), ckpt.get("pairs_per_s")
    print(f"pretrain {cfg.method} ({cfg.size}, {cfg.input_size}px): step {ckpt['step']}, epoch {ckpt['epoch']}; "
          f"{'%.1f' % rate if rate else '-'} pairs/s; {flops / 1e9 if flops else float('nan'):.1f} GFLOPs per step; "
          f"checkpoint {last}", flush=True)
    if cfg.num_bottleneck > 1:
        print(f"its encoder has {cfg.num_bottleneck - 1} register token(s) (reg_token); the zoo's ToBo backbones "
              f"load them", flush=True)
    print(f"evaluate it: python -m evalkit probe backbone={cfg.method}{'' if cfg.size == 's16' else '_vit_' + cfg.size} "
          f"backbone.weights={last} suite=metaworld", flush=True)
    return 0
