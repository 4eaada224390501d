"""One ``evalkit propagate`` run: a backbone, a benchmark, one setting or a grid of them, and their records.

The features of every video are extracted once (:class:`~evalkit.propagate.features.FeatureCache`)
and every setting is propagated from them; each (backbone, dataset, setting) gets one record under
``<results_dir>/propagation/``, written atomically, reused unless ``force``. A record has the
identity fields of a policy record (``cell``, ``benchmark_id``, the backbone's weights sha256,
``versions``, ``git_sha``, ``config``) and the metrics, the per-video scores, the seconds and the
frames per second of the feature extraction and of the propagation.
"""

from __future__ import annotations

import datetime as _dt
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from evalkit.errors import EvalkitError
from evalkit.propagate.datasets import FrameGeometry, PropagationDataset, make_dataset
from evalkit.propagate.knn import DEFAULT_BUDGET_MIB, propagate
from evalkit.propagate.settings import DEFAULT_PRESET, KnnSettings, grid_settings, preset

log = logging.getLogger(__name__)

PROPAGATION_SCHEMA = 1
METHOD_TAG = "knn-dino-v1"
"""In the benchmark id: the propagation rule (DINO's square window over every context frame, top-k
over all of them, soft labels in the queue). A change to the rule gets a new tag."""


@dataclass
class PropagateConfig:
    """Everything one run needs (``evalkit propagate``'s keys, see :mod:`evalkit.propagate.cli`)."""

    backbone: str
    dataset: str
    data_root: str
    weights: str | None = None
    backbone_options: dict[str, Any] = field(default_factory=dict)
    split: str | None = None
    knn: str = DEFAULT_PRESET
    overrides: dict[str, Any] = field(default_factory=dict)  # queue / radius / topk / temperature given
    sweep: str = "none"  # none | grid
    grid: dict[str, list[Any]] = field(default_factory=dict)
    frame: FrameGeometry | None = None  # None: the dataset's own
    videos: list[str] | None = None
    max_videos: int | None = None
    results_dir: Path = Path("./results")
    device: str = "cpu"
    force: bool = False
    budget_mib: float = DEFAULT_BUDGET_MIB
    resolved: dict[str, Any] = field(default_factory=dict)  # the command line's config, for the record

    def settings(self) -> list[KnnSettings]:
        """The settings to run: the preset with the given overrides, or the grid."""
        if self.sweep == "grid":
            return grid_settings(self.grid)
        if self.sweep != "none":
            from evalkit.errors import UnknownNameError

            raise UnknownNameError("sweep", self.sweep, ("none", "grid"))
        base = preset(self.knn, self.dataset)
        return [KnnSettings(**{**base.as_dict(), **self.overrides}).check()]


def record_path(results_dir: Path, cell: dict[str, Any], key: dict[str, Any]) -> Path:
    """``<results_dir>/propagation/<dataset>__<backbone>__<setting>__<hash>.json``."""
    from evalkit.fileio import stable_hash
    from evalkit.paths import inside

    name = f"{cell['dataset']}-{cell['split']}__{cell['backbone']}__{cell['settings']}__{stable_hash(key, 12)}.json"
    return inside(Path(results_dir) / "propagation", name.replace("/", "_"), what="propagation record")


def _select(videos: list[Any], names: list[str] | None, limit: int | None) -> list[Any]:
    if names:
        known = {v.name: v for v in videos}
        missing = [n for n in names if n not in known]
        if missing:
            raise EvalkitError(f"videos=: {', '.join(missing)} not in the split (it has {len(videos)} videos, "
                               f"e.g. {', '.join(list(known)[:5])})")
        videos = [known[n] for n in names]
    return videos[:limit] if limit else videos


def run_propagation(cfg: PropagateConfig, echo: bool = True) -> list[dict[str, Any]]:
    """Run ``cfg``: one record per setting (reused when it exists, unless ``cfg.force``)."""
    from evalkit.api import check_folders
    from evalkit.backbones import create_backbone
    from evalkit.fileio import stable_hash

    ds = make_dataset(cfg.dataset, cfg.data_root, cfg.split)  # the layout first: a one-line error
    videos = _select(ds.videos(), cfg.videos, cfg.max_videos)
    geometry = (cfg.frame or ds.geometry).check()
    all_settings = cfg.settings()
    check_folders(cfg.results_dir)
    model = create_backbone(cfg.backbone, weights=cfg.weights, device=cfg.device, **cfg.backbone_options)
    ident = model.identity()
    videos_id = stable_hash([v.name for v in videos], 8)
    bench = f"{ds.name}-{ds.split}|videos={len(videos)}({videos_id})|frames={_geometry_tag(geometry)}|{METHOD_TAG}"
    if model.precision != "fp32":
        bench += f"|embed={model.precision}"
    plans = []
    for s in all_settings:
        cell = {"dataset": ds.name, "split": ds.split, "backbone": model.name, "settings": s.tag()}
        key = {**cell, "benchmark_id": bench, "backbone_identity": ident, "knn": s.as_dict()}
        plans.append((s, cell, record_path(cfg.results_dir, cell, key)))
    todo = [p for p in plans if cfg.force or not p[2].exists()]
    records: dict[str, dict[str, Any]] = {}
    for s, cell, path in plans:
        if (s, cell, path) not in todo:
            from evalkit.records import load_record

            records[s.tag()] = {**load_record(path), "_reused": True, "_path": str(path)}
    if todo:
        records.update(_compute(cfg, ds, videos, geometry, model, bench, todo))
    out = [records[s.tag()] for s in all_settings]
    if echo:
        _print(ds, model.name, out, cfg.sweep == "grid")
    return out


def _geometry_tag(g: FrameGeometry) -> str:
    return f"{g.rule}{'x'.join(str(s) for s in g.size)}" + (f"m{g.multiple}" if g.rule != "exact" else "")


@dataclass
class _Pass:
    """What one pass over the videos measured, per setting (keyed by :meth:`KnnSettings.tag`)."""

    cache: Any
    scores: dict[str, list[dict[str, Any]]]
    prop_seconds: dict[str, float]
    score_seconds: float = 0.0
    frames: int = 0
    sizes: set = field(default_factory=set)
    started: float = field(default_factory=time.perf_counter)


def _propagate_videos(cfg: PropagateConfig, ds: PropagationDataset, videos: list[Any], geometry: FrameGeometry,
                      model: Any, settings: list[KnnSettings]) -> _Pass:
    """Features once per video (cached), then every setting's propagation and scores."""
    from evalkit.propagate.features import FeatureCache

    run = _Pass(FeatureCache(), {s.tag(): [] for s in settings}, {s.tag(): 0.0 for s in settings})
    for i, video in enumerate(videos):
        input_size = geometry.input_size(*first_frame_size(video))
        feats, frame_size = run.cache.get_or_compute(model, ds.name, video, input_size)
        grid = tuple(feats.shape[1:3])
        run.sizes.add((*frame_size, *input_size, *grid))
        first = ds.first_labels(video, frame_size, input_size, grid)
        flat = torch.from_numpy(feats).to(cfg.device).reshape(feats.shape[0], -1, feats.shape[-1])
        run.frames += len(video.frames)
        for s in settings:
            t0 = time.perf_counter()
            soft = propagate(flat, first.reshape(first.shape[0], -1), grid, s, cfg.budget_mib)
            soft = soft.reshape(soft.shape[0], soft.shape[1], *grid).cpu()
            run.prop_seconds[s.tag()] += time.perf_counter() - t0
            t0 = time.perf_counter()
            run.scores[s.tag()].append(ds.score(video, soft, frame_size, input_size))
            run.score_seconds += time.perf_counter() - t0
        log.info("propagate %s [%d/%d] %s: %d frames", ds.name, i + 1, len(videos), video.name, len(video.frames))
    return run


def _record(cfg: PropagateConfig, ds: PropagationDataset, videos: list[Any], geometry: FrameGeometry, model: Any,
            bench: str, todo: list[tuple[KnnSettings, dict, Path]], s: KnnSettings, cell: dict,
            run: _Pass, created: str) -> dict[str, Any]:
    """The record of setting ``s`` (its metrics checked finite first: no record of an undefined score)."""
    from evalkit.records import git_sha, package_versions
    from evalkit.runner import peak_rss_mib

    sc = run.scores[s.tag()]
    result = ds.summarise(sc)
    bad = [k for k, v in result.items() if not math.isfinite(v)]
    if bad:
        raise EvalkitError(f"{ds.title}: {', '.join(bad)} undefined over {len(videos)} video(s) (nothing to score: "
                           f"no annotated object, frame or joint after the first frame); no record written")
    per_video = [{"video": v["video"], "frames": v["frames"],
                  **{k: round(x, 4) if math.isfinite(x) else None for k, x in ds.summarise([v]).items()}} for v in sc]
    prop_s = run.prop_seconds[s.tag()]
    prop_fps = run.frames / prop_s if prop_s > 0 else None
    cache = run.cache
    return {
        "kind": "propagation", "propagation_schema": PROPAGATION_SCHEMA, "created": created,
        "cell": cell, "benchmark_id": bench,
        "primary_metric": ds.primary,
        "metrics": {k: round(v, 4) for k, v in result.items()},
        "settings": s.as_dict(),
        "preset": cfg.knn if cfg.sweep == "none" else None,
        "sweep": ({"grid": [x.tag() for x, _, _ in todo], "size": len(todo)} if cfg.sweep == "grid" else None),
        "dataset": {"name": ds.name, "title": ds.title, "split": ds.split, "root": str(ds.root),
                    "videos": len(videos), "frames": run.frames, "geometry": geometry.as_dict(),
                    "sizes": [{"frame": list(z[0:2]), "input": list(z[2:4]), "grid": list(z[4:6])}
                              for z in sorted(run.sizes)]},
        "per_video": per_video,
        "backbone": {"name": model.name, "arch": model.arch, "inputs": model.inputs,
                     "weights_source": model.weights.source, "weights_sha256": model.weights.sha256,
                     "weights_notes": model.weights.notes, "preprocessing": model.preprocessing.as_dict(),
                     "precision": model.precision,
                     "pos_interpolation": getattr(model, "pos_interpolation", "bicubic")},
        "feature_cache": {"hits": cache.stats.hits, "computed": cache.stats.computed,
                          "frames_extracted": cache.stats.frames_extracted},
        "seconds": {"features": round(cache.stats.seconds, 3), "propagation": round(prop_s, 3),
                    "scoring": round(run.score_seconds, 3), "wall": round(time.perf_counter() - run.started, 3)},
        "frames_per_s": {"features": cache.stats.frames_per_s,
                         "propagation": round(prop_fps, 3) if prop_fps else None},
        "memory": {"peak_rss_mib": peak_rss_mib()},
        "versions": package_versions(),
        "git_sha": git_sha(),
        "config": cfg.resolved,
    }


def _compute(cfg: PropagateConfig, ds: PropagationDataset, videos: list[Any], geometry: FrameGeometry,
             model: Any, bench: str, todo: list[tuple[KnnSettings, dict, Path]]) -> dict[str, dict[str, Any]]:
    """Propagate with every setting of ``todo`` and write one record each."""
    from evalkit.fileio import atomic_write_json

    run = _propagate_videos(cfg, ds, videos, geometry, model, [s for s, _, _ in todo])
    created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    records = [(s, path, _record(cfg, ds, videos, geometry, model, bench, todo, s, cell, run, created))
               for s, cell, path in todo]  # every setting's metrics checked before any record is written
    out = {}
    for s, path, record in records:
        atomic_write_json(path, record)
        out[s.tag()] = {**record, "_path": str(path)}
    return out


def first_frame_size(video: Any) -> tuple[int, int]:
    """``(height, width)`` of a video's first frame, read from the file's header."""
    from PIL import Image

    with Image.open(video.frames[0]) as im:
        w, h = im.size
    return h, w


LABELS = {"jf_mean": "J&F", "j_mean": "J", "f_mean": "F", "miou": "mIoU", "pck@0.1": "PCK@0.1", "pck@0.2": "PCK@0.2"}


def _line(rec: dict[str, Any]) -> str:
    return ", ".join(f"{LABELS.get(k, k)} {v:.1f}" for k, v in rec["metrics"].items())


def _print(ds: PropagationDataset, backbone: str, recs: list[dict[str, Any]], grid: bool) -> None:
    first = next((r for r in recs if not r.get("_reused")), recs[0])
    fps = first["frames_per_s"]
    for r in recs:
        print(f"{ds.name} {ds.split} {backbone} {r['cell']['settings']}: {_line(r)} "
              f"({r['dataset']['videos']} videos, {r['dataset']['frames']} frames; "
              f"{'reused' if r.get('_reused') else 'new'} record {Path(r['_path']).name})", flush=True)
    if not all(r.get("_reused") for r in recs):
        feat = f"{fps['features']:.2f} frames/s" if fps.get("features") else "all cached"
        print(f"features: {feat} ({first['feature_cache']['computed']} videos extracted, "
              f"{first['feature_cache']['hits']} from the cache); propagation: "
              f"{fps['propagation']:.2f} frames/s per setting", flush=True)
    if grid:
        best = max(recs, key=lambda r: (r["metrics"][r["primary_metric"]], r["cell"]["settings"]))
        print(f"grid of {len(recs)} settings (queue x radius x topk x temperature); best by "
              f"{LABELS.get(best['primary_metric'], best['primary_metric'])}: {best['cell']['settings']} "
              f"({_line(best)})", flush=True)

