"""Behaviour cloning on cached demo embeddings, with periodic evaluation."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch

from evalkit.config import EvalPoint, TrainConfig
from evalkit.errors import EvalkitError
from evalkit.policies.bc import BCPolicy, conditioning, history_indices
from evalkit.progress import progress as progress_bar

log = logging.getLogger(__name__)


@dataclass
class BCDataset:
    """Demo embeddings, proprio and actions of concatenated episodes.

    Attributes:
        embeddings: ``float32 [N, D]`` one row per step.
        proprio: ``float32 [N, P]``.
        actions: ``float32 [N, A]``.
        episode_ends: ``[E]`` cumulative end offsets.
        goals: ``float32 [N, G]`` the goal-image embedding of each step's episode, or ``None``
            (tasks without a goal image). The policy sees it between the frame embeddings and
            the proprioception.
    """

    embeddings: torch.Tensor
    proprio: torch.Tensor
    actions: torch.Tensor
    episode_ends: torch.Tensor
    goals: torch.Tensor | None = None

    @classmethod
    def from_episodes(cls, embeddings: list[np.ndarray], proprio: list[np.ndarray],
                      actions: list[np.ndarray], goals: list[np.ndarray] | None = None) -> "BCDataset":
        """Concatenate per-episode arrays; ``goals`` holds one ``[G]`` goal embedding per episode."""
        ends = np.cumsum([len(a) for a in actions])
        goal_rows = (torch.from_numpy(np.concatenate([np.repeat(np.asarray(g, np.float32).reshape(1, -1), len(a), 0)
                                                      for g, a in zip(goals, actions)])).float()
                     if goals is not None else None)
        return cls(torch.from_numpy(np.concatenate(embeddings)).float(),
                   torch.from_numpy(np.concatenate(proprio)).float(),
                   torch.from_numpy(np.concatenate(actions)).float(),
                   torch.from_numpy(ends).long(), goal_rows)

    def conditioning(self) -> torch.Tensor:
        """What the policy gets beside the frames: ``[goal embedding ++ proprio]`` (proprio alone without goals)."""
        return conditioning(self.goals, self.proprio)

    def __len__(self) -> int:
        return self.actions.shape[0]


def make_optimizer(policy: BCPolicy, cfg: TrainConfig) -> torch.optim.Optimizer:
    """Adam or AdamW per the protocol."""
    if cfg.optimizer == "adam":
        return torch.optim.Adam(policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    raise EvalkitError(f"unknown optimizer '{cfg.optimizer}'; choose one of: adam, adamw")


def train_bc(
    policy: BCPolicy,
    data: BCDataset,
    cfg: TrainConfig,
    seed: int,
    on_eval: Callable[[EvalPoint], None],
    device: str = "cpu",
    progress: bool = True,
) -> dict[str, Any]:
    """Train ``policy`` by MSE on actions; call ``on_eval(point)`` at each point of the plan.

    Training runs whole epochs over the demos (:meth:`TrainConfig.plan`): a shuffled pass, or
    ``floor(N / batch)`` minibatches drawn with replacement, per ``cfg.sampling``. The
    evaluation before training (``eval_at_start``) runs with the untrained policy.

    Returns:
        ``{"losses": [mean loss per epoch], "seconds": training seconds (evaluations excluded),
        "optimizer_steps": n, "epochs": n}``.
    """
    gen = torch.Generator().manual_seed(seed)
    hist = history_indices(data.episode_ends, policy.config.history if policy.config.fusion != "none" else 1)
    emb, prop, act = data.embeddings.to(device), data.conditioning().to(device), data.actions.to(device)
    opt = make_optimizer(policy, cfg)
    n = len(data)
    plan = cfg.plan(n)
    due = {p.epochs: p for p in plan.evaluations}
    losses: list[float] = []
    steps = 0
    train_seconds = 0.0
    if 0 in due:
        on_eval(due[0])
    bar = progress_bar(total=plan.epochs, desc="train", unit="epoch", enabled=progress, leave=False)
    try:
        for epoch in range(1, plan.epochs + 1):
            t0 = time.perf_counter()
            policy.train()
            batches = _epoch_batches(cfg, n, plan.batches_per_epoch, gen)
            losses.append(_train_epoch(policy, opt, batches, hist, emb, prop, act, device))
            steps += len(batches)
            if not math.isfinite(losses[-1]):
                raise EvalkitError(f"training loss is {losses[-1]} in epoch {epoch} (by optimiser step {steps}); "
                                   "no record written")
            train_seconds += time.perf_counter() - t0
            bar.update(1)
            bar.set_postfix(loss=f"{losses[-1]:.4f}", steps=steps)
            if epoch in due:
                on_eval(due[epoch])
    finally:
        bar.close()
    return {"losses": losses, "seconds": train_seconds, "optimizer_steps": steps, "epochs": plan.epochs}


def _epoch_batches(cfg: TrainConfig, n: int, batches_per_epoch: int, gen: torch.Generator) -> list[torch.Tensor]:
    """The sample indices of one epoch's minibatches, drawn from ``gen``: a shuffled pass in
    ``batch_size`` slices (a last slice of one sample left out: BatchNorm1d cannot train on it), or
    ``batches_per_epoch`` minibatches drawn with replacement, per ``cfg.sampling``."""
    if cfg.sampling == "shuffle":
        order = torch.randperm(n, generator=gen)
        batches = [order[i : i + cfg.batch_size] for i in range(0, n, cfg.batch_size)]
        return [b for b in batches if len(b) > 1]
    return [torch.randint(0, n, (cfg.batch_size,), generator=gen) for _ in range(batches_per_epoch)]


def _train_epoch(policy: BCPolicy, opt: torch.optim.Optimizer, batches: list[torch.Tensor], hist: torch.Tensor,
                 emb: torch.Tensor, prop: torch.Tensor, act: torch.Tensor, device: str) -> float:
    """One optimiser step per minibatch (MSE on the actions; the frames of each sample's history
    ``hist``); the mean loss over the minibatches (0 without any)."""
    total = 0.0
    for idx in batches:
        frames = emb[hist[idx].to(device)]
        pred = policy(frames, prop[idx] if policy.proprio_dim else None)
        loss = torch.nn.functional.mse_loss(pred, act[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        total += loss.item()
    return total / max(len(batches), 1)
