"""Typed configuration: dataclass schemas for the Hydra config groups, and their resolution.

The YAML files under ``evalkit/conf`` are data; these dataclasses say what each field is
and validate a composed config (unknown keys and wrong types are errors). A protocol is
resolved per suite: the suite config's ``protocols.<name>`` section overrides the generic
protocol file, and the result is what a run record stores.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from omegaconf import DictConfig, OmegaConf

from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings
from evalkit.policies.bc import BCPolicyConfig


@dataclass
class TrainConfig:
    """Behaviour-cloning optimisation.

    Attributes:
        unit: ``epoch`` (passes over the demos) or ``step`` (optimiser steps).
        length: Training length in ``unit``s.
        batch_size: Samples per optimiser step.
        optimizer: ``adam`` or ``adamw``.
        lr: Learning rate.
        weight_decay: Weight decay.
        eval_every: Evaluate every this many ``unit``s.
        eval_at_end: Also evaluate after the last unit (if not already on the schedule).
    """

    unit: str = "epoch"
    length: int = 100
    batch_size: int = 256
    optimizer: str = "adam"
    lr: float = 1e-3
    weight_decay: float = 0.0
    eval_every: int = 5
    eval_at_end: bool = True

    def eval_points(self) -> list[int]:
        """The units after which an evaluation runs, ascending."""
        points = list(range(self.eval_every, self.length + 1, self.eval_every)) if self.eval_every > 0 else []
        if self.eval_at_end and (not points or points[-1] != self.length):
            points.append(self.length)
        return points


@dataclass
class EvalConfig:
    """Policy rollouts.

    Attributes:
        episodes: Episodes per evaluation.
        seed_mode: ``same``: every evaluation uses episode seeds ``seed*1000 + j``;
            ``per_eval``: evaluation ``i`` uses base ``seed + i``.
    """

    episodes: int = 25
    seed_mode: str = "same"

    def episode_seeds(self, seed: int, eval_index: int) -> list[int]:
        """Seeds of the episodes of evaluation ``eval_index``."""
        if self.seed_mode not in ("same", "per_eval"):
            raise EvalkitError(f"unknown eval.seed_mode '{self.seed_mode}'; choose one of: same, per_eval")
        base = seed if self.seed_mode == "same" else seed + eval_index
        return [base * 1000 + j for j in range(self.episodes)]


@dataclass
class ProtocolConfig:
    """An evaluation protocol, resolved for one suite.

    Attributes:
        name: ``paper``, ``quick`` or a user protocol.
        description: One line.
        demos: Demonstrations per task.
        render_size: Square render size in pixels.
        crop_pct: Centre-crop fraction: frames are resized to ``input_size / crop_pct``
            before the crop (0.875: Resize(256) + CenterCrop(224); 1.0: no crop).
        precision: Backbone precision: ``fp32``, ``bf16``, or ``auto`` (bf16 only where a short
            probe at start shows it faster than fp32 on the device; the record and the
            benchmark id name the precision used).
        train: Optimisation.
        eval: Rollouts.
    """

    name: str = "paper"
    description: str = ""
    demos: int = 25
    render_size: int = 256
    crop_pct: float = 0.875
    precision: str = "fp32"
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def as_dict(self) -> dict[str, Any]:
        """Plain data for records."""
        return asdict(self)


def _typed(schema: type, node: Any, what: str) -> Any:
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema), node)
        return OmegaConf.to_object(merged)
    except Exception as exc:  # omegaconf validation errors
        msg = str(exc).strip().splitlines()[0]
        raise EvalkitError(f"invalid {what} config: {msg}") from exc


def resolve_protocol(protocol: DictConfig | dict, suite_cfg: DictConfig | dict | None,
                     explicit: list[str] | None = None, task: str | None = None) -> ProtocolConfig:
    """The protocol file merged with the suite's ``protocols.<name>`` section.

    Args:
        protocol: The composed ``protocol`` node.
        suite_cfg: The composed ``suite`` node (its ``protocols`` section).
        explicit: ``key=value`` overrides given by the user (relative to the protocol node,
            e.g. ``demos=2``); they win over the suite's and the task's sections.
        task: With a task, its ``protocols.<name>.tasks.<task>`` section (where an original
            protocol differs per task, e.g. TriFinger's move_cube) is merged over the suite's.
    """
    proto = OmegaConf.create(OmegaConf.to_container(protocol, resolve=True) if isinstance(protocol, DictConfig)
                             else protocol)
    per_suite = {}
    if suite_cfg is not None:
        sections = OmegaConf.select(OmegaConf.create(suite_cfg), "protocols") or {}
        per_suite = sections.get(proto.get("name"), {}) if sections else {}
    per_suite = OmegaConf.create(per_suite or {})
    per_task = per_suite.pop("tasks", None) or {}
    merged = OmegaConf.merge(proto, per_suite, per_task.get(task, {}) if task else {},
                             OmegaConf.from_dotlist(list(explicit or [])))
    merged.pop("seeds", None)  # which seeds to sweep is not part of a run (evalkit.sweep.protocol_seeds)
    return _typed(ProtocolConfig, merged, "protocol")


def policy_config(node: DictConfig | dict) -> BCPolicyConfig:
    """The policy group's node as a :class:`BCPolicyConfig` (its ``name`` key is dropped)."""
    data = OmegaConf.to_container(OmegaConf.create(node), resolve=True)
    data.pop("name", None)
    return _typed(BCPolicyConfig, data, "policy")


def render_settings(node: DictConfig | dict, protocol: ProtocolConfig) -> RenderSettings:
    """Render settings from the ``render`` node; null width/height take the protocol's size."""
    data = OmegaConf.to_container(OmegaConf.create(node), resolve=True)
    data["width"] = data.get("width") or protocol.render_size
    data["height"] = data.get("height") or protocol.render_size
    return _typed(RenderSettings, data, "render")


def protocol_differences(protocol: ProtocolConfig, reference: ProtocolConfig) -> dict[str, Any]:
    """Fields of ``protocol`` that differ from ``reference`` (dotted keys -> value)."""
    def flat(d: dict, prefix: str = "") -> dict:
        out = {}
        for k, v in d.items():
            if isinstance(v, dict):
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out

    a, b = flat(protocol.as_dict()), flat(reference.as_dict())
    return {k: v for k, v in a.items() if k not in ("name", "description") and b.get(k) != v}
