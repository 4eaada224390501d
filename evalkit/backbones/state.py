"""``backbone=state``: the state oracle. Its "embedding" is the simulator's own observation.

No rendering and no network: at every step the policy sees the task's low-dimensional
observation (:meth:`evalkit.envs.base.TaskEnv.observation`: MetaWorld's 39-D vector,
Adroit's mj_envs observation, dm_control's observation dict flattened, the kitchen ``-v3`` envs'
joints, goal and end-effector-to-site offsets, TriFinger's fingertips, cube pose and goal) beside the proprioception. It checks behaviour
cloning and evaluation apart from vision: a task whose BC-from-state success is far below its
expert's has a problem that no backbone can be blamed for.

Records name it plainly (``backbone.inputs: state``; ``cam=none|render=none|inputs=state-oracle-v4``
in the benchmark id), and ``evalkit report`` keeps it out of every table of vision backbones.
"""

from __future__ import annotations

import hashlib
from typing import Any, ClassVar

import torch

from evalkit.backbones.base import Backbone, Preprocessing, WeightsInfo
from evalkit.backbones.registry import register_backbone
from evalkit.errors import EvalkitError

STATE_ORACLE_VERSION = 4
"""Bumped when a suite's observation changes (2: Franka Kitchen's includes the desk shift; 3: DMC's is
read after a forward pass, so finger_spin's touch sensors are the current state's, as in the
training observations; 4: Franka Kitchen's is the original ``-v3`` envs' observation keys, without
velocities, instead of ``qpos ++ qvel ++ desk shift``); part of the oracle's architecture name, so of its benchmark ids and records."""


class StateOracle(Backbone):
    """The simulator's observation as the embedding; its size is the task's (known at run time)."""

    inputs: ClassVar[str] = "state"

    def __init__(self, **kwargs: Any):
        super().__init__(
            name="state", arch=f"state-oracle-v{STATE_ORACLE_VERSION}", embed_dim=0, preprocessing=Preprocessing(),
            weights=WeightsInfo(source="none: the simulator's state observation",
                                sha256=hashlib.sha256(f"evalkit-state-oracle-v{STATE_ORACLE_VERSION}".encode())
                                .hexdigest(),
                                notes=["state oracle: no frames, no network; not a vision backbone"]),
            **kwargs)

    def embed(self, images: torch.Tensor) -> torch.Tensor:
        raise EvalkitError("backbone=state embeds no frames: its embedding is the environment's observation()")


@register_backbone("state", arch="state-oracle",
                   description="state oracle: the simulator's low-dimensional observation, no rendering (a BC check)")
def state(weights: str | None = None, **overrides: Any) -> Backbone:
    """The state oracle (``precision`` and ``batch_size`` are accepted and have no effect)."""
    if weights not in (None, "random"):
        raise EvalkitError("backbone=state takes no weights: its embedding is the simulator's observation")
    unknown = set(overrides) - {"precision", "batch_size", "pool", *Preprocessing.__dataclass_fields__}
    if unknown:
        raise EvalkitError(f"unknown backbone option(s) {sorted(unknown)} for backbone=state")
    return StateOracle()
