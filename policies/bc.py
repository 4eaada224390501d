"""Behaviour-cloning policies: BatchNorm1d over [embedding history ++ proprio], then an MLP.

Two variants from the literature, both expressed by :class:`BCPolicyConfig`:

- CortexBench (mjrl ``FCNetworkWithBatchNorm``): hidden (256, 256, 256), ReLU,
  3-frame "flare" history ``[e_{t-1} - e_{t-2}, e_t - e_{t-1}, e_t]``; the input BatchNorm's
  weight and bias start scaled by 1e-2 (mjrl's ``BatchNormMLP`` scales the last two registered
  parameters, which are the BatchNorm's there).
- R3M (``FCNetwork``): hidden (256, 256), tanh, no history; the same 1e-2 rule hits the last
  Linear layer, because R3M's network registers the BatchNorm first.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

HISTORY_FUSIONS = ("flare", "stack", "none")
ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "gelu": nn.GELU}
INIT_SCALE_TARGETS = ("none", "input_batchnorm", "last_linear")


@dataclass
class BCPolicyConfig:
    """A BC policy's shape.

    Attributes:
        hidden: Hidden layer sizes, e.g. ``[256, 256, 256]``.
        activation: ``relu``, ``tanh`` or ``gelu``.
        history: Number of frames in the history (1 = current frame only).
        fusion: ``flare`` (differences + current), ``stack`` (concatenate) or ``none``.
        batchnorm: BatchNorm1d over the whole input first.
        init_scale: Multiply the initial parameters of ``init_scale_target`` by this
            (PyTorch's default initialisation otherwise).
        init_scale_target: ``input_batchnorm`` (the input BatchNorm's weight and bias: what
            mjrl's ``BatchNormMLP`` scales by 1e-2, meaning to scale the last layer, because
            its network registers the BatchNorm after the Linear layers), ``last_linear``
            (the output layer's weight and bias) or ``none``.
        dropout: Dropout after each hidden activation.
    """

    hidden: list[int] = field(default_factory=lambda: [256, 256, 256])
    activation: str = "relu"
    history: int = 3
    fusion: str = "flare"
    batchnorm: bool = True
    init_scale: float = 1.0
    init_scale_target: str = "none"
    dropout: float = 0.0


def fuse_history(frames: torch.Tensor, fusion: str) -> torch.Tensor:
    """Fuse embeddings ``[B, K, D]`` (oldest first) into ``[B, K*D]``.

    ``flare`` gives ``[e_1 - e_0, ..., e_{K-1} - e_{K-2}, e_{K-1}]``; ``stack`` concatenates.
    """
    if fusion not in HISTORY_FUSIONS:
        raise ValueError(f"unknown history fusion '{fusion}'; choose one of: {', '.join(HISTORY_FUSIONS)}")
    if fusion == "none" or frames.shape[1] == 1:
        return frames[:, -1] if fusion == "none" else frames.flatten(1)
    if fusion == "stack":
        return frames.flatten(1)
    diffs = frames[:, 1:] - frames[:, :-1]
    return torch.cat([diffs.flatten(1), frames[:, -1]], dim=1)


def conditioning(goals: torch.Tensor | None, proprio: torch.Tensor | None) -> torch.Tensor | None:
    """What the policy gets beside the frame history, in its one order: ``[goal embedding ++
    proprio]`` (``[N, G + P]``); either part may be absent (``None``: neither is there)."""
    parts = [t for t in (goals, proprio) if t is not None]
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)


def history_indices(episode_ends: torch.Tensor, history: int) -> torch.Tensor:
    """For each step of concatenated episodes, the indices of its ``history`` frames.

    At the start of an episode the history is filled with the first frame.

    Args:
        episode_ends: Cumulative end offsets of each episode, ``[E]``.
        history: Frames per sample.

    Returns:
        ``[N, history]`` long tensor of frame indices, oldest first.
    """
    starts = torch.cat([torch.zeros(1, dtype=torch.long), episode_ends[:-1].long()])
    n = int(episode_ends[-1])
    idx = torch.arange(n)
    ep = torch.bucketize(idx, episode_ends.long(), right=True)
    first = starts[ep]
    offsets = torch.arange(history - 1, -1, -1)  # history-1 ... 0
    return torch.maximum(idx[:, None] - offsets[None, :], first[:, None])


class BCPolicy(nn.Module):
    """BatchNorm1d over [fused embedding history ++ proprio] -> MLP -> action.

    Args:
        embed_dim: Size of one frame's embedding.
        proprio_dim: Size of the proprioception vector (0 for none).
        action_dim: Size of the action.
        config: The policy's shape.
    """

    def __init__(self, embed_dim: int, proprio_dim: int, action_dim: int, config: BCPolicyConfig):
        super().__init__()
        if config.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation '{config.activation}'; choose one of: {', '.join(ACTIVATIONS)}")
        self.config = config
        self.embed_dim, self.proprio_dim, self.action_dim = embed_dim, proprio_dim, action_dim
        k = 1 if config.fusion == "none" else config.history
        self.input_dim = k * embed_dim + proprio_dim
        self.norm = nn.BatchNorm1d(self.input_dim) if config.batchnorm else nn.Identity()
        layers: list[nn.Module] = []
        sizes = [self.input_dim, *config.hidden]
        for a, b in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(a, b), ACTIVATIONS[config.activation]()]
            if config.dropout > 0:
                layers.append(nn.Dropout(config.dropout))
        layers.append(nn.Linear(sizes[-1], action_dim))
        self.mlp = nn.Sequential(*layers)
        self._scale_init(config)

    def _scale_init(self, config: BCPolicyConfig) -> None:
        if config.init_scale_target not in INIT_SCALE_TARGETS:
            raise ValueError(f"unknown init_scale_target '{config.init_scale_target}'; choose one of: "
                             f"{', '.join(INIT_SCALE_TARGETS)}")
        if config.init_scale_target == "none":
            return
        if config.init_scale_target == "input_batchnorm" and not config.batchnorm:
            raise ValueError("init_scale_target=input_batchnorm needs batchnorm=true")
        module = self.norm if config.init_scale_target == "input_batchnorm" else self.mlp[-1]
        with torch.no_grad():
            module.weight.mul_(config.init_scale)
            module.bias.mul_(config.init_scale)

    def features(self, frames: torch.Tensor, proprio: torch.Tensor | None) -> torch.Tensor:
        """Policy input from embeddings ``[B, history, D]`` and proprio ``[B, P]``."""
        x = fuse_history(frames, self.config.fusion)
        if self.proprio_dim:
            x = torch.cat([x, proprio.to(x.dtype)], dim=1)
        return x

    def forward(self, frames: torch.Tensor, proprio: torch.Tensor | None = None) -> torch.Tensor:
        """Mean action ``[B, action_dim]``."""
        return self.mlp(self.norm(self.features(frames, proprio)))
