"""The pretraining loop: AdamW with the MAE-family schedule, checkpoints in the official layout,
bit-exact resume, one process or DistributedDataParallel.

- Optimiser: AdamW, betas (0.9, 0.95), weight decay 0.05 except on biases, norms and tokens;
  learning rate ``blr * global batch / 256`` (items per step, before repeated sampling, as the
  MAE-family scripts count ``eff_batch_size``), linear warm-up over ``warmup_epochs`` then cosine
  decay to ``min_lr``, set per optimiser step (MAE's ``adjust_learning_rate``).
- Checkpoints: ``{'model', 'optimizer', 'epoch', 'scaler', 'args'}`` as the MAE-family scripts
  save them (``args`` an ``argparse.Namespace``), plus ``step``, ``batch`` (batches of the
  epoch done), ``flops_per_step`` and ``pairs_per_s``; written atomically to
  ``checkpoint-last.pth`` at every epoch end and when the run stops, and kept as
  ``checkpoint-<epoch>.pth`` every ``save_every`` epochs. ``resume=auto`` continues from
  ``checkpoint-last.pth``: model, optimiser and scaler states, and the position in the data.
  The data order is a function of (seed, epoch) and the masking of (seed, step, sample), so a
  resumed run continues the uninterrupted run's loss curve exactly (a test checks it).
- Several processes (``torchrun``): gloo on CPU, NCCL on CUDA, a DistributedSampler per rank;
  rank 0 writes the checkpoints.
- FLOPs of one optimiser step (forward and backward, :class:`torch.utils.flop_counter.FlopCounterMode`)
  and the throughput in frame pairs per second are printed and stored in the checkpoint.
"""

from __future__ import annotations

import argparse
import io
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

import torch

from evalkit.errors import EvalkitError
from evalkit.pretrain.models import MaskedPretrainer, ModelConfig, check_ablations, mask_noise

log = logging.getLogger(__name__)


@dataclass
class PretrainConfig(ModelConfig):
    """Everything a pretraining run depends on (``python -m evalkit pretrain`` keys ``pretrain.<field>``):
    the network and objective (:class:`~evalkit.pretrain.models.ModelConfig`'s fields), then these."""

    batch_size: int = 64  # frame pairs per optimiser step over all processes, before repeated sampling
    repeats: int = 2  # repeated sampling: pairs drawn per clip and item
    epochs: int = 400
    epoch_length: int | None = None  # items per epoch (None: one per clip)
    steps: int | None = None  # stop after this many optimiser steps in all (None: run every epoch)
    blr: float = 1.5e-4
    min_lr: float = 0.0
    warmup_epochs: float = 40
    weight_decay: float = 0.05
    betas: tuple[float, float] = (0.9, 0.95)
    gap_min: int = 4  # frames at 30 fps
    gap_max: int = 96
    temporal_difference: bool = True  # False: the target frame is its own reference (the paper's ablation)
    crop_scale: tuple[float, float] = (0.5, 1.0)
    seed: int = 0
    save_every: int = 20  # keep checkpoint-<epoch>.pth every this many epochs
    log_every: int = 20  # a progress line every this many steps
    loader_workers: int = 0  # DataLoader worker processes per rank
    precision: str = "auto"  # bf16 autocast on CUDA; fp32 on CPU unless bf16 asked for
    device: str = "cpu"
    data: str = ""
    out: str = ""
    resume: str = "auto"  # auto: continue from <out>/checkpoint-last.pth if present; never: start over
    suite_episodes: int = 8  # data=suite:...: expert episodes per task (half perturbed)
    suite_camera: str | None = None
    notes: dict[str, Any] = field(default_factory=dict)

    def model_config(self) -> ModelConfig:
        return ModelConfig(**{f.name: getattr(self, f.name) for f in fields(ModelConfig)})


def param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """No weight decay on biases, norm weights and tokens (1-D or token parameters), as MAE."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (no_decay if p.ndim <= 1 or name.endswith("token") else decay).append(p)
    return [{"params": no_decay, "weight_decay": 0.0}, {"params": decay, "weight_decay": weight_decay}]


def learning_rate(cfg: PretrainConfig, epoch_float: float) -> float:
    """MAE's schedule at a fractional epoch: linear warm-up, then half-cycle cosine to ``min_lr``."""
    base = cfg.blr * cfg.batch_size / 256  # items per step, as the MAE-family scripts' eff_batch_size
    if epoch_float < cfg.warmup_epochs:
        return base * epoch_float / cfg.warmup_epochs
    span = max(cfg.epochs - cfg.warmup_epochs, 1e-12)
    return cfg.min_lr + (base - cfg.min_lr) * 0.5 * (1.0 + math.cos(math.pi * (epoch_float - cfg.warmup_epochs) / span))


@dataclass
class Dist:
    """This process's place: rank and world size (1, 0 without torchrun)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str) -> Dist:
    """Join the process group ``torchrun`` set up (``WORLD_SIZE`` > 1), else a single process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    return Dist(dist.get_rank(), dist.get_world_size())


def batch_noise(model: MaskedPretrainer, cfg: PretrainConfig, step: int, items: torch.Tensor) -> torch.Tensor:
    """Masking noise for a batch of dataset items ``[b]`` with ``repeats`` pairs each: ``[b * r, N]``."""
    ids = (items.reshape(-1, 1) * cfg.repeats + torch.arange(cfg.repeats)).reshape(-1)
    return mask_noise(model.num_patches, cfg.seed, step, ids)


def step_loss(model: Any, core: MaskedPretrainer, cfg: PretrainConfig, batch: dict[str, torch.Tensor], step: int,
              device: torch.device, autocast: Any) -> dict[str, torch.Tensor]:
    """The losses of one batch (pairs flattened over repeats)."""
    ref = batch["reference"].flatten(0, 1).to(device, non_blocking=True)
    tgt = batch["target"].flatten(0, 1).to(device, non_blocking=True)
    noise = batch_noise(core, cfg, step, batch["index"]).to(device)
    with autocast:
        return model(ref, tgt, noise)


def save_checkpoint(path: Path, state: dict[str, Any]) -> Path:
    """``torch.save`` through a temporary file and a rename (never a partial checkpoint)."""
    from evalkit.fileio import atomic_write_bytes

    buf = io.BytesIO()
    torch.save(state, buf)
    return atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path) -> dict[str, Any]:
    """A checkpoint written by :func:`save_checkpoint`, read weights-only."""
    from evalkit.backbones.checkpoint import read_checkpoint

    ckpt = read_checkpoint(path)
    missing = {"model", "optimizer", "epoch", "scaler", "args", "step", "batch"} - set(ckpt)
    if missing:
        raise EvalkitError(f"{path} is not an evalkit pretraining checkpoint (missing {sorted(missing)}); "
                           f"move it away or use resume=never")
    return ckpt


def measure_flops(core: MaskedPretrainer, cfg: PretrainConfig, batch: dict[str, torch.Tensor],
                  device: torch.device) -> int:
    """FLOPs of one forward and backward pass on ``batch`` (gradients discarded)."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        out = step_loss(core, core, cfg, batch, 0, device, torch.autocast("cpu", enabled=False))
        out["loss"].backward()
    core.zero_grad(set_to_none=True)
    return int(counter.get_total_flops())


def pretrain(cfg: PretrainConfig, dataset: Any, on_step: Callable[[dict[str, Any]], None] | None = None) -> Path:
    """Train ``cfg.method`` on ``dataset`` (items: ``{"reference", "target": [r, 3, S, S], "index"}``)
    and return the last checkpoint's path. ``on_step`` sees every step's figures (tests read the losses)."""
    run = _Run(cfg)
    run.resume()
    while run.epoch < cfg.epochs and (cfg.steps is None or run.step < cfg.steps):
        run.train_epoch(dataset, on_step)
        if run.dist.main:
            save_checkpoint(run.last, run.state())
            if run.batch_done == 0 and cfg.save_every and run.epoch % cfg.save_every == 0:
                save_checkpoint(run.out / f"checkpoint-{run.epoch}.pth", run.state())
    if run.dist.main and not run.last.exists():
        save_checkpoint(run.last, run.state())
    if run.dist.world > 1:  # every rank returns once rank 0's last checkpoint is on disk
        torch.distributed.barrier()
    return run.last


class _Run:
    """The state of one pretraining run: model, optimiser, position (epoch, batch, step), figures."""

    def __init__(self, cfg: PretrainConfig):
        check_ablations(cfg)
        self.cfg = cfg
        self.dist = init_distributed(cfg.device)
        self.out = Path(cfg.out)
        if self.dist.main:
            self.out.mkdir(parents=True, exist_ok=True)
        self.last = self.out / "checkpoint-last.pth"
        if cfg.device.startswith("cuda"):
            # this node's GPU of the rank: LOCAL_RANK (torchrun, the Slurm launcher), else the global rank
            local = int(os.environ.get("LOCAL_RANK", self.dist.rank))
            self.device = torch.device(f"cuda:{local % max(torch.cuda.device_count(), 1)}")
        else:
            self.device = torch.device(cfg.device)
        torch.manual_seed(cfg.seed)
        self.core = MaskedPretrainer(cfg.model_config()).to(self.device)
        self.model: Any = self.core
        if self.dist.world > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.model = torch.nn.parallel.DistributedDataParallel(self.core, device_ids=ids)
        self.opt = torch.optim.AdamW(param_groups(self.core, cfg.weight_decay), lr=0.0, betas=tuple(cfg.betas))
        bf16 = cfg.precision == "bf16" or (cfg.precision == "auto" and self.device.type == "cuda")
        self.autocast = torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16)
        self.epoch = self.batch_done = self.step = 0
        self.flops: int | None = None
        self.pairs_per_s: float | None = None
        self._t0: float | None = None
        self._pairs = 0
        self.per_rank = cfg.batch_size // self.dist.world
        if self.per_rank * self.dist.world != cfg.batch_size:
            raise EvalkitError(f"pretrain.batch_size={cfg.batch_size} does not split over {self.dist.world} processes")

    def resume(self) -> None:
        """With ``resume=auto``, continue from ``checkpoint-last.pth`` where it exists."""
        if self.cfg.resume != "auto" or not self.last.exists():
            return
        ckpt = load_checkpoint(self.last)
        self.core.load_state_dict(ckpt["model"])
        self.opt.load_state_dict(ckpt["optimizer"])
        self.epoch, self.batch_done, self.step = int(ckpt["epoch"]), int(ckpt["batch"]), int(ckpt["step"])
        self.flops, self.pairs_per_s = ckpt.get("flops_per_step"), ckpt.get("pairs_per_s")
        if self.dist.main:
            log.info("pretrain: resumed from %s at epoch %d, batch %d, step %d", self.last, self.epoch,
                     self.batch_done, self.step)

    def state(self) -> dict[str, Any]:
        """The checkpoint: the MAE-family keys, and where the run is."""
        return {"model": self.core.state_dict(), "optimizer": self.opt.state_dict(), "epoch": self.epoch,
                "batch": self.batch_done, "step": self.step, "scaler": {},
                "args": argparse.Namespace(**{**asdict(self.cfg), "world_size": self.dist.world,
                                              "target_mask_ratio": self.cfg.target_mask_ratio}),
                "flops_per_step": self.flops, "pairs_per_s": self.pairs_per_s}

    def loader(self, dataset: Any) -> Any:
        """This epoch's batches: the order a function of (seed, epoch), sharded per rank."""
        from torch.utils.data import DataLoader, DistributedSampler, RandomSampler

        if hasattr(dataset, "set_epoch"):
            dataset.set_epoch(self.epoch)
        if self.dist.world > 1:
            sampler = DistributedSampler(dataset, num_replicas=self.dist.world, rank=self.dist.rank, shuffle=True,
                                         seed=self.cfg.seed, drop_last=True)
            sampler.set_epoch(self.epoch)
        else:
            sampler = RandomSampler(dataset, generator=torch.Generator().manual_seed(self.cfg.seed * 100_003 + self.epoch))
        loader = DataLoader(dataset, batch_size=self.per_rank, sampler=sampler, drop_last=True,
                            num_workers=self.cfg.loader_workers)
        if len(loader) == 0:
            raise EvalkitError(f"pretrain: {len(dataset)} items make no batch of {self.per_rank}; "
                               f"lower pretrain.batch_size")
        return loader

    def train_epoch(self, dataset: Any, on_step: Callable[[dict[str, Any]], None] | None) -> None:
        """The rest of this epoch (from ``batch_done``), or up to ``cfg.steps``."""
        cfg = self.cfg
        loader = self.loader(dataset)
        per_epoch = len(loader)
        for i, batch in enumerate(loader):
            if i < self.batch_done:  # resumed inside this epoch: these batches were trained on already
                continue
            if self.flops is None:
                self.flops = measure_flops(self.core, cfg, batch, self.device) * self.dist.world
            figures = self.train_step(batch, learning_rate(cfg, self.epoch + i / per_epoch))
            self.batch_done = i + 1
            if on_step is not None:
                on_step(figures)
            if self.dist.main and (self.step % cfg.log_every == 0 or self.step == 1):
                rate = f"{self.pairs_per_s:.1f} pairs/s" if self.pairs_per_s else ""
                log.info("pretrain %s: step %d epoch %d loss %.4f lr %.2e %s", cfg.method, self.step, self.epoch,
                         figures["loss"], figures["lr"], rate)
            if cfg.steps is not None and self.step >= cfg.steps:
                break
        if self.batch_done >= per_epoch:
            self.epoch, self.batch_done = self.epoch + 1, 0

    def train_step(self, batch: dict[str, torch.Tensor], lr: float) -> dict[str, Any]:
        """One optimiser step at ``lr``; its figures."""
        for g in self.opt.param_groups:
            g["lr"] = lr
        losses = step_loss(self.model, self.core, self.cfg, batch, self.step, self.device, self.autocast)
        self.opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        self.opt.step()
        self.step += 1
        if self._t0 is None:
            self._t0 = time.perf_counter()  # the first step (allocation, kernel choice) is not timed
        else:
            self._pairs += self.cfg.batch_size * self.cfg.repeats
            self.pairs_per_s = self._pairs / (time.perf_counter() - self._t0)
        return {"step": self.step, "epoch": self.epoch, "lr": lr,
                **{k: float(v.detach()) for k, v in losses.items()}}
