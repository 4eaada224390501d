"""One evaluation cell end to end: demos -> frames -> cached embeddings -> BC training -> rollouts -> record.

A cell is (suite, task, camera, backbone + weights, protocol, seed). :func:`run_cell` is
what ``python -m evalkit run`` calls for every task; it is also the Python entry point. The cell's
demos, their embeddings and the BC dataset come from :mod:`evalkit.demo_data` (its names are
importable from here too).
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from evalkit.backbones.base import Backbone
from evalkit.config import EvalPoint, ProtocolConfig, protocol_differences
from evalkit.demo_data import (TrainingData, demo_embeddings, demo_goal_embeddings, demo_state_observations,
                               external_goal_embeddings, training_data)
from evalkit.envs.base import Suite
from evalkit.errors import EvalkitError
from evalkit.rollout import Evaluator
from evalkit.policies.bc import BCPolicy, BCPolicyConfig
from evalkit.records import git_sha, machine_facts, package_versions, record_path, summarise, write_record
from evalkit.render import RenderSettings, gl_backend
from evalkit.train import train_bc

__all__ = ["CellSpec", "TrainedRun", "TrainingData", "benchmark_id", "build_record", "check_cell", "demo_embeddings",
           "demo_goal_embeddings", "demo_state_observations", "external_goal_embeddings", "memory_figures", "peak_rss_mib", "run_cell",
           "settings_hash", "train_and_evaluate", "training_data"]

log = logging.getLogger(__name__)


def settings_hash(protocol: ProtocolConfig, policy: BCPolicyConfig | None) -> str:
    """8 hex digits over every protocol and policy setting (name and description aside).

    In the benchmark id, so a protocol whose values change (e.g. the paper schedule made exact)
    gets another id, and its records are never averaged with those of the old values.
    """
    from evalkit.fileio import stable_hash

    settings = {k: v for k, v in protocol.as_dict().items() if k not in ("name", "description")}
    return stable_hash({"protocol": settings, "policy": policy.__dict__ if policy is not None else None}, 8)


def benchmark_id(suite: Suite, camera: str, render: RenderSettings, protocol: ProtocolConfig,
                 reference: ProtocolConfig | None, precision: str, inputs: str = "pixels",
                 policy: BCPolicyConfig | None = None) -> str:
    """The id under which numbers are comparable: simulator + assets, camera, render, protocol.

    :attr:`CellSpec.bench_id` adds who made the demos (``|demos=<expert name>`` or
    ``|demos=external``).

    Every difference from the suite's ``paper`` protocol is named, e.g.
    ``metaworld3.1.1-mujoco3.3.0|cam=top_cap2|render=224x224-nosh-norefl-ms0|protocol=quick(demos=5,...)``.
    """
    proto = protocol.name
    if reference is not None:  # also a paper protocol with overrides: protocol=paper(demos=100)
        diffs = protocol_differences(protocol, reference)
        diffs.pop("precision", None)
        if diffs:
            proto += "(" + ",".join(f"{k}={v}" for k, v in sorted(diffs.items())) + ")"
    rendered = inputs == "pixels"  # else what the policy reads instead, e.g. state-oracle-v4
    parts = [suite.benchmark_tag(), f"cam={camera if rendered else 'none'}",
             f"render={suite.render_tag(render) if rendered else 'none'}", f"protocol={proto}",
             f"settings={settings_hash(protocol, policy)}"]
    if not rendered:
        parts.append(f"inputs={inputs}")  # the state oracle: not comparable with any vision backbone
    elif precision != "fp32":
        parts.append(f"embed={precision}")
    return "|".join(parts)


@dataclass
class CellSpec:
    """Everything that defines one run."""

    suite: Suite
    task: str
    camera: str
    backbone: Backbone
    protocol: ProtocolConfig
    reference_protocol: ProtocolConfig | None
    policy: BCPolicyConfig
    policy_name: str
    render: RenderSettings
    seed: int
    results_dir: Path
    device: str = "cpu"
    num_envs: int | None = None
    num_workers: int | None = 0
    cache_frames: bool = True
    force: bool = False
    progress: bool = True
    resolved_config: dict[str, Any] = field(default_factory=dict)
    loggers: dict[str, Any] = field(default_factory=dict)  # tensorboard, wandb (evalkit.logging_utils)
    video: dict[str, Any] = field(default_factory=dict)  # enabled, episodes, fps (evalkit.video)
    demos_path: Path | None = None  # demos recorded elsewhere (suite.load_external_demos); None: the expert's

    @functools.cached_property
    def demo_source(self) -> str:
        """Who made the demonstrations: the suite's expert for the task, by name, or ``external``.

        An expert's name changes with its behaviour (its demos are stored under it), so records
        trained on another expert's demos get another benchmark id and are never reused or
        averaged with these.
        """
        from evalkit.demos import DemoNoise, demo_expert_name

        if self.demos_path:
            return "external"
        return demo_expert_name(self.suite.make_expert(self.task).name, DemoNoise.from_protocol(self.protocol))

    @property
    def bench_id(self) -> str:
        bid = benchmark_id(self.suite, self.camera, self.render, self.protocol, self.reference_protocol,
                           self.backbone.precision,
                           self.backbone.inputs if self.backbone.inputs == "pixels" else self.backbone.arch, self.policy)
        return f"{bid}|demos={self.demo_source}"

    def cell(self) -> dict[str, Any]:
        """The record's identity: a run with the same cell reuses the record."""
        return {
            "suite": self.suite.name, "task": self.task, "camera": self.camera,
            "backbone": self.backbone.name, "protocol": self.protocol.name, "seed": self.seed,
            "benchmark_id": self.bench_id, "backbone_identity": self.backbone.identity(),
            "policy": self.policy.__dict__, "protocol_settings": self.protocol.as_dict(),
            **({"demos_path": str(self.demos_path)} if self.demos_path else {}),
        }


def run_cell(spec: CellSpec) -> dict[str, Any]:
    """Run one cell (or reuse its record) and return the record."""
    from evalkit.records import load_record

    path = record_path(spec.results_dir, spec.cell())
    if path.exists() and not spec.force:
        log.info("reusing record %s (force=true runs again)", path)
        record = load_record(path)
        record["_reused"] = True
        return record
    from evalkit.records import cell_id
    from evalkit.sweep import running_marker

    readable = {k: v for k, v in spec.cell().items() if k in ("suite", "task", "camera", "backbone", "protocol", "seed")}
    with running_marker(spec.results_dir, cell_id(spec.cell()), readable):  # a killed worker leaves it: the sweep names the cell
        return _run_new_cell(spec, path)


def _run_new_cell(spec: CellSpec, path: Path) -> dict[str, Any]:
    """Run ``spec`` and write its record at ``path``: demos and their embeddings, then BC with
    its evaluations, then the record."""
    check_cell(spec)
    times = {"demos": 0.0, "render": 0.0, "embed": 0.0, "train": 0.0, "rollout": 0.0}
    torch.manual_seed(spec.seed)
    np.random.seed(spec.seed % (2**32))
    data = training_data(spec, times)
    run = train_and_evaluate(spec, data, times)
    record = build_record(spec, data, run, times)
    write_record(path, record)
    record["_path"] = str(path)
    return record


def peak_rss_mib() -> float:
    """This process's peak resident set size (MiB), as the kernel counts it (``getrusage``)."""
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return round(peak / (2**20 if sys.platform == "darwin" else 2**10), 1)


def memory_figures(workers: int) -> dict[str, Any]:
    """The record's ``memory``: this process's peak, the largest worker's, and a bound on the cell's
    total: this process plus ``workers`` processes (the most the cell runs at once: its demo workers
    end before its rollout workers start) each at the largest worker's peak."""
    from evalkit.rollout_worker import worker_peak_rss_mib

    # each worker's own peak (VmHWM), read before it stops: RUSAGE_CHILDREN would also count any
    # subprocess started from this process (git), whose peak starts at this process's size
    main, child = peak_rss_mib(), worker_peak_rss_mib()
    return {"peak_rss_mib": main, "worker_peak_rss_mib": child,
            "total_peak_rss_mib_bound": round(main + workers * child, 1)}


def _most_workers(spec: CellSpec, run: TrainedRun) -> int:
    """The most worker processes the cell ran at once: its rollout workers, or its demo workers'
    limit (``num_workers``), whichever is larger."""
    from evalkit.workers import resolve_num_workers

    return max(int(run.rollout_times.get("workers") or 0), resolve_num_workers(spec.num_workers, 1 << 20))


def check_cell(spec: CellSpec) -> None:
    """Settings that cannot go together, refused before any work."""
    for key in ("demo_noise", "demo_noise_corr", "demo_max_steps"):
        if spec.demos_path and getattr(spec.protocol, key):
            raise EvalkitError(f"protocol.{key} applies to the demos evalkit's expert records; "
                               "drop it, or drop demos_path=")
    if spec.backbone.inputs == "state" and spec.demos_path:
        raise EvalkitError("backbone=state reads the simulator states of evalkit's own demos; "
                           "drop demos_path= (external demo files hold frames, not states)")


@dataclass
class TrainedRun:
    """What training with periodic evaluation produced."""

    train: dict[str, Any]
    evaluations: list[dict[str, Any]]
    highest: dict[str, float]
    final: dict[str, float]
    best: int
    input_dim: int
    video_files: list[str]
    rollout_times: dict[str, Any]


def train_and_evaluate(spec: CellSpec, data: TrainingData, times: dict[str, float]) -> TrainedRun:
    """Behaviour cloning with the protocol's evaluations (scalars and videos where asked for)."""
    from evalkit.logging_utils import run_logger
    from evalkit.records import cell_id
    from evalkit.video import VideoKeeper

    suite, task, task_spec = spec.suite, spec.task, spec.suite.task_spec(spec.task)
    policy = BCPolicy(data.embed_dim, data.goal_dim + task_spec.proprio_dim, task_spec.action_dim,
                      spec.policy).to(spec.device)
    evaluator = Evaluator(suite, task, spec.camera, spec.render, spec.backbone,
                          num_envs=spec.num_envs or spec.protocol.eval.episodes, num_workers=spec.num_workers,
                          device=spec.device, max_steps=spec.protocol.eval.max_steps,
                          progress=spec.progress,
                          video_episodes=int(spec.video.get("episodes", 1)) if spec.video.get("enabled") else 0)
    evaluations: list[dict[str, Any]] = []
    run_name = cell_id(spec.cell())
    scalars = run_logger(spec.loggers, run_name, spec.results_dir, spec.resolved_config)
    unit_name = spec.protocol.train.unit
    videos = (VideoKeeper(spec.results_dir / "videos" / run_name, suite.primary_metric, unit_name,
                          int(spec.video.get("fps", 20))) if spec.video.get("enabled") else None)

    def on_eval(point: EvalPoint) -> None:
        t = time.perf_counter()
        unit = point.epochs if unit_name == "epoch" else point.steps
        seeds = spec.protocol.eval.episode_seeds(spec.seed, point)
        res = evaluator.evaluate(policy, seeds, label=f"{task} {unit_name} {unit}",
                                 stop_on_done=spec.protocol.eval.stop_on_done)
        res = {unit_name: unit, "epochs": point.epochs, "optimizer_steps": point.steps, **res}
        evaluations.append(res)
        times["rollout"] += time.perf_counter() - t
        scalars.scalars({f"eval/{m}": res[m] for m in suite.metrics}, unit)
        if videos is not None:
            videos.add(unit, res, evaluator.video_frames)
        log.info("%s %s %d: %s", task, unit_name, unit, ", ".join(f"{m}={res[m]:.3f}" for m in suite.metrics))

    try:
        train = train_bc(policy, data.dataset, spec.protocol.train, spec.seed, on_eval, device=spec.device,
                         progress=spec.progress)
        times["train"] = train["seconds"]
        if scalars.enabled:
            for epoch, loss in enumerate(train["losses"], 1):
                scalars.scalars({"train/loss": loss}, epoch)
        highest, final, best = summarise(evaluations, suite.metrics, suite.lower_is_better)
        scalars.scalars({**{f"highest/{m}": v for m, v in highest.items()},
                         **{f"final/{m}": v for m, v in final.items()}}, spec.protocol.train.length)
        video_files = [str(p) for p in videos.write()] if videos is not None else []
    finally:
        evaluator.close()
        scalars.close()
    return TrainedRun(train, evaluations, highest, final, best, policy.input_dim, video_files,
                      evaluator.times.as_dict())


def build_record(spec: CellSpec, data: TrainingData, run: TrainedRun, times: dict[str, float]) -> dict[str, Any]:
    """The run's record: its cell, the evaluations and their summary, and everything that made them."""
    suite = spec.suite
    return {
        "cell": {k: v for k, v in spec.cell().items() if k in ("suite", "task", "camera", "backbone", "protocol", "seed")},
        "benchmark_id": spec.bench_id,
        "primary_metric": suite.primary_metric,
        "highest": run.highest,  # the metrics of one evaluation: the one with the best primary metric
        "highest_evaluation": run.best,  # its index in "evaluations" (the earlier one on a tie)
        "final": run.final,
        "evaluations": run.evaluations,
        "backbone": {
            "name": spec.backbone.name, "arch": spec.backbone.arch, "embed_dim": data.embed_dim,
            "inputs": spec.backbone.inputs,
            "weights_source": spec.backbone.weights.source, "weights_sha256": spec.backbone.weights.sha256,
            "weights_notes": spec.backbone.weights.notes, "preprocessing": spec.backbone.preprocessing.as_dict(),
            "precision": spec.backbone.precision, "precision_choice": spec.backbone.precision_choice,
            "pool": getattr(spec.backbone, "pool", None),
        },
        "protocol": {**spec.protocol.as_dict(), "seeds": spec.protocol.seeds,  # the seeds the protocol asks for
                     "differences_from_paper": (protocol_differences(spec.protocol, spec.reference_protocol)
                                                if spec.reference_protocol else {})},
        "policy": {"name": spec.policy_name, **spec.policy.__dict__, "input_dim": run.input_dim},
        "render": {**spec.render.quality(), "backend": gl_backend()},
        "demos": {**data.demos.summary(), "expert_note": suite.expert_note(spec.task)},
        "training": {"loss_first": run.train["losses"][0] if run.train["losses"] else None,
                     "loss_last": run.train["losses"][-1] if run.train["losses"] else None,
                     "optimizer_steps": run.train["optimizer_steps"],
                     "epochs": run.train["epochs"],
                     # the mean loss of the epoch before each evaluation (None: before training)
                     "loss_at_evaluations": [run.train["losses"][e["epochs"] - 1] if e["epochs"] else None
                                             for e in run.evaluations]},
        "embedding_cache": data.cache_stats,
        **({"videos": run.video_files} if run.video_files else {}),
        "seconds": {**{k: round(v, 2) for k, v in times.items()}, "rollout_breakdown": run.rollout_times},
        "memory": memory_figures(_most_workers(spec, run)),  # peak resident memory so far
        "versions": package_versions(suite.versions()),
        "machine": machine_facts(spec.device),  # what the floats' last bits depend on: CPU, threads, device
        "git_sha": git_sha(),
        "config": spec.resolved_config,
    }
