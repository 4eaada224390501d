"""Typed configuration: dataclass schemas for the Hydra config groups, and their resolution.

The YAML files under ``evalkit/conf`` are data; these dataclasses say what each field is
and validate a composed config (unknown keys and wrong types are errors). A protocol is
resolved per suite: the suite's ``protocols[<name>]`` values (:attr:`evalkit.envs.Suite.protocols`,
``suite.protocols.<name>`` in the composed config) override the generic
protocol file, and the result is what a run record stores. :func:`validate` range-checks a
composed config and a resolved protocol against :data:`RULES` (:mod:`evalkit.config_rules`, whose
names are importable from here too).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from evalkit.config_rules import (MAX_RENDER_SIZE, MAX_SEED, MIN_RENDER_SIZE, RULES, Rule, _ABSENT, _lookup,
                                  check_override, parse_override_value)
from evalkit.errors import EvalkitError

if TYPE_CHECKING:  # imported where used, so that the CLI's checks (RULES) import neither torch, nor
    # numpy, nor omegaconf: the policy module imports torch, evalkit.render numpy
    from omegaconf import DictConfig

    from evalkit.policies.bc import BCPolicyConfig
    from evalkit.render import RenderSettings


__all__ = ["MAX_RENDER_SIZE", "MAX_SEED", "MIN_RENDER_SIZE", "RULES", "SAMPLINGS", "SEED_MODES", "EvalConfig",
           "EvalPoint", "ProtocolConfig", "Rule", "TrainConfig", "TrainPlan", "check_override", "parse_override_value",
           "policy_config", "protocol_differences", "render_settings", "resolve_protocol", "validate"]

SAMPLINGS = ("shuffle", "replacement")
SEED_MODES = ("same", "epoch")


@dataclass(frozen=True)
class EvalPoint:
    """When one evaluation runs: after ``epochs`` BC epochs and ``steps`` optimiser steps.

    ``epochs == 0`` is the rollout before any training (``eval_at_start``).
    """

    epochs: int
    steps: int


@dataclass(frozen=True)
class TrainPlan:
    """A protocol's training laid out for a dataset: epochs, minibatches per epoch, evaluations."""

    epochs: int
    batches_per_epoch: int
    evaluations: tuple[EvalPoint, ...]


@dataclass
class TrainConfig:
    """Behaviour-cloning optimisation, organised in epochs over the demos as the original loops.

    Attributes:
        unit: ``epoch``: ``length`` and ``eval_every`` count BC epochs (CortexBench, TriFinger);
            ``step``: they count optimiser steps (R3M: training still runs whole epochs, an
            evaluation follows the epoch in which the step count reaches or crosses a multiple of
            ``eval_every``, and training stops after the first epoch that ends past ``length``).
        length: Training length in ``unit``s.
        batch_size: Samples per optimiser step.
        optimizer: ``adam`` or ``adamw``.
        lr: Learning rate.
        weight_decay: Weight decay.
        sampling: ``shuffle``: each epoch is a shuffled pass in ``ceil(N / batch_size)``
            minibatches (a PyTorch ``DataLoader(shuffle=True)``: CortexBench, TriFinger);
            ``replacement``: each epoch is ``floor(N / batch_size)`` minibatches drawn with
            replacement (mjrl's and R3M's ``BC.fit``: ``np.random.choice(N, size=batch)``).
        eval_every: Evaluate every this many ``unit``s (0: never on a schedule).
        eval_offset: With ``unit=epoch``, evaluate after ``k * eval_every + eval_offset`` epochs
            (k >= 1). CortexBench's ``epoch % 5 == 0 and epoch > 0`` on its 0-based epoch index,
            checked after training that epoch, is ``eval_every=5, eval_offset=1``: after 6, 11,
            ..., 96 epochs.
        eval_at_start: Also roll out once before training; it counts in "highest" (TriFinger).
        eval_at_end: Also evaluate after the last epoch (if not already on the schedule).
    """

    unit: str = "epoch"
    length: int = 100
    batch_size: int = 256
    optimizer: str = "adam"
    lr: float = 1e-3
    weight_decay: float = 0.0
    sampling: str = "shuffle"
    eval_every: int = 5
    eval_offset: int = 0
    eval_at_start: bool = False
    eval_at_end: bool = True

    def check(self) -> None:
        """Raise :class:`EvalkitError` naming the first bad field (numbers: the ranges in :data:`RULES`)."""
        if self.unit not in ("epoch", "step"):
            raise EvalkitError(f"protocol.train.unit must be epoch or step, got '{self.unit}'")
        if self.sampling not in SAMPLINGS:
            raise EvalkitError(f"protocol.train.sampling must be one of {', '.join(SAMPLINGS)}, got '{self.sampling}'")
        for key, value in asdict(self).items():
            rule = RULES.get(f"protocol.train.{key}")
            if rule is not None:
                rule.check(f"protocol.train.{key}", value)

    def batches_per_epoch(self, n_samples: int) -> int:
        """Optimiser steps in one epoch over ``n_samples`` (a last minibatch of one sample is
        skipped: BatchNorm cannot train on it)."""
        if self.sampling == "replacement":
            return n_samples // self.batch_size
        full, rest = divmod(n_samples, self.batch_size)
        return full + (1 if rest > 1 else 0)

    def eval_points(self) -> list[int]:
        """With ``unit=epoch``: the epoch counts after which an evaluation runs, ascending."""
        first = self.eval_every + self.eval_offset
        points = list(range(first, self.length + 1, self.eval_every)) if self.eval_every > 0 else []
        if self.eval_at_end and (not points or points[-1] != self.length):
            points.append(self.length)
        return points

    def plan(self, n_samples: int) -> TrainPlan:
        """The epochs, minibatches per epoch and evaluation points of training on ``n_samples``.

        Raises:
            EvalkitError: the dataset is too small for one minibatch.
        """
        self.check()
        per_epoch = self.batches_per_epoch(n_samples)
        if per_epoch < 1:
            raise EvalkitError(f"{n_samples} demo steps give no minibatch of {self.batch_size} "
                               f"(sampling={self.sampling}); lower protocol.train.batch_size or add demos")
        evals = [EvalPoint(0, 0)] if self.eval_at_start else []
        if self.unit == "epoch":
            evals += [EvalPoint(e, e * per_epoch) for e in self.eval_points()]
            return TrainPlan(self.length, per_epoch, tuple(evals))
        epochs, steps = 0, 0
        while True:  # R3M: whole epochs until the step count exceeds the length
            last, epochs, steps = steps, epochs + 1, steps + per_epoch
            due = self.eval_every > 0 and steps // self.eval_every > last // self.eval_every
            if steps > self.length:
                if due or self.eval_at_end:
                    evals.append(EvalPoint(epochs, steps))
                break
            if due:
                evals.append(EvalPoint(epochs, steps))
        return TrainPlan(epochs, per_epoch, tuple(evals))


@dataclass
class EvalConfig:
    """Policy rollouts.

    Attributes:
        episodes: Episodes per evaluation.
        seed_mode: ``same``: every evaluation runs episodes ``seed + j`` (CortexBench:
            ``sample_paths(base_seed=seed)``, mjrl seeding episode ``j`` with ``base_seed + j``);
            ``epoch``: the evaluation after BC epoch index ``e`` (0-based: the epoch just
            trained) runs episodes ``seed + e + j`` (R3M's ``base_seed = seed + epoch``).
        stop_on_done: End an episode when the environment says it is done (mjrl's sampler:
            Adroit pen when the pen drops); ``false`` runs every episode to the horizon.
        max_steps: End every episode after at most this many steps; ``None`` (every shipped
            protocol): the task's horizon. For smoke checks and tests, whose numbers are not the
            protocol's: a set value is named in the benchmark id.
    """

    episodes: int = 25
    seed_mode: str = "same"
    stop_on_done: bool = True
    max_steps: int | None = None

    def episode_seeds(self, seed: int, point: EvalPoint) -> list[int]:
        """Seeds of the episodes of the evaluation at ``point``."""
        if self.seed_mode not in SEED_MODES:
            raise EvalkitError(f"unknown eval.seed_mode '{self.seed_mode}'; choose one of: {', '.join(SEED_MODES)}")
        base = seed if self.seed_mode == "same" else seed + max(point.epochs - 1, 0)
        return [base + j for j in range(self.episodes)]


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
        interpolation: The resize interpolation the original pipeline uses (TriFinger's
            ``vit_transforms``: ``bicubic``), over the backbone's own; ``None`` keeps the
            backbone's (``backbone.interpolation=`` overrides both).
        demo_noise: Standard deviation of Gaussian noise added to every action the expert
            executes while its demos are recorded (action units, then clipped to the action
            space); the demos store the expert's own, noise-free action as the label, at the
            states the noisy rollout visited (DART, Laskey et al. 2017). 0 (every shipped
            protocol): noise-free demos. Demos with noise are stored and named apart
            (``<expert>+noise<sigma>``).
        demo_noise_corr: Lag-1 autocorrelation of that noise, in ``[0, 1)``: each action entry's
            noise is a stationary AR(1) process (:class:`evalkit.demos.DemoNoise`), so it drifts
            the arm off the expert's path for several steps at a time (correlation time about
            ``1 / (1 - corr)`` steps). 0 (the default): independent draws per step. Named in the
            demos' name (``<expert>+noise<sigma>corr<corr>``).
        demo_max_steps: Train on at most this many steps of each demo, from its start (the
            demos are recorded, kept and stored whole; the frames of the steps left out are
            neither rendered nor embedded). ``None`` (every shipped protocol): whole demos. For
            smoke checks, tests and data ablations: a set value is named in the benchmark id.
        train: Optimisation.
        eval: Rollouts.
        seeds: The run seeds the protocol asks for (``seeds=protocol`` sweeps them; the report
            marks a cell with fewer). Which seeds exist is not a setting of one run: it is kept
            in the record's ``protocol`` section but not in :meth:`as_dict` (cell, settings hash,
            benchmark id).
    """

    name: str = "paper"
    description: str = ""
    demos: int = 25
    render_size: int = 256
    crop_pct: float = 0.875
    precision: str = "fp32"
    interpolation: str | None = None
    demo_noise: float = 0.0
    demo_noise_corr: float = 0.0
    demo_max_steps: int | None = None
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    seeds: list[int] | None = None

    def as_dict(self) -> dict[str, Any]:
        """The settings a run's numbers depend on, as plain data (records, cells, ids).

        ``demo_noise``, ``demo_noise_corr``, ``demo_max_steps`` and ``eval.max_steps`` appear only
        when they are set:
        a protocol without them has the record cell, settings hash and benchmark id it had
        before the settings existed. ``seeds`` never does.
        """
        out = asdict(self)
        out.pop("seeds")
        if not self.demo_noise:
            out.pop("demo_noise")
        if not self.demo_noise_corr:
            out.pop("demo_noise_corr")
        if self.demo_max_steps is None:
            out.pop("demo_max_steps")
        if self.eval.max_steps is None:
            out["eval"].pop("max_steps")
        return out


def _typed(schema: type, node: Any, what: str) -> Any:
    from omegaconf import OmegaConf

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
    from omegaconf import DictConfig, OmegaConf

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
    seeds = merged.pop("seeds", None)  # checked as evalkit.sweep.protocol_seeds checks it
    resolved = _typed(ProtocolConfig, merged, "protocol")
    if seeds is not None:
        from evalkit.sweep import _as_seeds

        resolved.seeds = _as_seeds(seeds, f"protocol {resolved.name} seeds")
    return resolved


def policy_config(node: DictConfig | dict) -> BCPolicyConfig:
    """The policy group's node as a :class:`BCPolicyConfig` (its ``name`` key is dropped)."""
    from omegaconf import OmegaConf

    from evalkit.policies.bc import BCPolicyConfig

    data = OmegaConf.to_container(OmegaConf.create(node), resolve=True)
    data.pop("name", None)
    return _typed(BCPolicyConfig, data, "policy")


def render_settings(node: DictConfig | dict, protocol: ProtocolConfig) -> RenderSettings:
    """Render settings from the ``render`` node; null width/height take the protocol's size."""
    from omegaconf import OmegaConf

    from evalkit.render import RenderSettings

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


def validate(cfg: Any = None, protocol: ProtocolConfig | None = None) -> None:
    """Range-check a configuration before any work starts.

    Args:
        cfg: A composed configuration (the CLI's Hydra config, or a plain dict of the same
            shape: ``{"seed": 0, "render": {"width": 64}, "protocol": {"demos": 5}}``); keys
            that are absent are not checked.
        protocol: A resolved protocol (:func:`resolve_protocol`): its fields are checked
            against the ``protocol.*`` rules, then :meth:`TrainConfig.check`.

    Raises:
        ValueRangeError: one line naming the first bad key, its valid range and the value.
        EvalkitError: a protocol's train or eval setting that is not one of its choices.

    Example:
        >>> validate({"seed": 1.5})
        Traceback (most recent call last):
        evalkit.errors.ValueRangeError: seed must be an integer in [0, 2147483647], got 1.5
    """
    if cfg is not None:
        for key, rule in RULES.items():
            value = _lookup(cfg, key)
            if value is not _ABSENT:
                rule.check(key, value)
    if protocol is not None:
        data = protocol.as_dict()
        for key, rule in RULES.items():
            if key.startswith("protocol."):
                value = _lookup(data, key[len("protocol."):])
                if value is not _ABSENT:
                    rule.check(key, value)
        protocol.train.check()
        if protocol.demo_noise_corr and not protocol.demo_noise:
            raise EvalkitError("protocol.demo_noise_corr shapes the demos' execution noise: "
                               "set protocol.demo_noise > 0 too, or drop it")
        if protocol.eval.seed_mode not in SEED_MODES:
            raise EvalkitError(f"protocol.eval.seed_mode must be one of {', '.join(SEED_MODES)}, "
                               f"got '{protocol.eval.seed_mode}'")
