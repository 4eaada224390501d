"""``python -m evalkit propagate backbone=<name> dataset=davis|vip|jhmdb data_root=<folder> [key=value ...]``.

Keys are read with ``run``'s grammar (Hydra's override parser, :func:`evalkit.arguments.parse_key_values`):
top-level keys, ``backbone.<field>=`` (the fields every backbone node has: weights, precision, ...),
``frame.<rule|size|multiple>=`` (the network input geometry) and ``grid.<axis>=[...]`` (``sweep=grid``'s
values). Every value is checked before a frame is read; a missing or misplaced dataset folder is a
one-line error naming what is missing.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, List, Optional

from evalkit.errors import UnknownKeyError, UsageError

USAGE = """usage: python -m evalkit propagate backbone=<name> dataset=davis|vip|jhmdb data_root=<folder> [key=value ...]

Video label propagation with frozen patch features (DINO's k-NN protocol): the first frame's
labels (DAVIS object masks, VIP part masks, JHMDB joints as heat maps) are carried through each
video by the top-k most similar patches of the first frame and of the `queue` preceding frames,
within `radius` patches, weighted by a softmax at `temperature`. Prints DAVIS J&F / J / F, VIP
mIoU or JHMDB PCK@0.1 / PCK@0.2 and writes one record per setting under
<results_dir>/propagation/. Features are extracted once per video and cached under $EVALKIT_HOME.

required:
  backbone=<name>           a ViT from the registry (python -m evalkit list); backbone.weights=<file|random>
  dataset=davis|vip|jhmdb   data_root=<folder> in the dataset's official layout (docs/label-propagation.md)
settings:
  knn=rsp|dino|cropmae      the released code whose defaults to use (default rsp: the paper follows RSP)
  queue=<m> radius=<r> topk=<k> temperature=<t>   override one value of the preset
  sweep=grid                every combination of grid.queue=[7,20,30] grid.radius=[12,20,30]
                            grid.topk=[5,7,10] grid.temperature=[0.1,0.7]; prints the best setting
data:
  split=<name>              davis: val (ImageSets/2017/<split>.txt); vip: val (lists/<split>_videos.txt);
                            jhmdb: 1 (splits/*_test_split<k>.txt)
  frame.rule=short|long|exact frame.size=[480] frame.multiple=64   the network input (default: the dataset's)
  videos=[a,b] max_videos=<n>   a subset of the split (quick checks)
other:
  results_dir=<dir> (default ./results)  device=cpu|cuda  force=true  budget_mib=256 (affinity block bound)

example:
  python scripts/make_tiny_davis.py /tmp/tiny_davis
  python -m evalkit propagate backbone=random_vit_s16 backbone.weights=random dataset=davis data_root=/tmp/tiny_davis
"""


@dataclass
class PropagateArgs:
    """The top-level keys of ``evalkit propagate``."""

    backbone: Optional[str] = None
    dataset: Optional[str] = None
    data_root: Optional[str] = None
    split: Optional[str] = None
    knn: str = "rsp"
    queue: Optional[int] = None
    radius: Optional[int] = None
    topk: Optional[int] = None
    temperature: Optional[float] = None
    sweep: str = "none"
    videos: Optional[List[str]] = None
    max_videos: Optional[int] = None
    results_dir: str = "./results"
    device: str = "cpu"
    force: bool = False
    budget_mib: float = 256.0


@dataclass
class BackboneArgs:
    """``backbone.<field>=``: the fields of every backbone node (:data:`evalkit.arguments.BACKBONE_FIELDS`)."""

    weights: Optional[str] = None
    precision: Optional[str] = None
    pool: Optional[str] = None
    resize: Optional[int] = None
    input_size: Optional[int] = None
    crop: Optional[str] = None
    interpolation: Optional[str] = None
    batch_size: Optional[int] = None
    which: Optional[str] = None


@dataclass
class FrameArgs:
    """``frame.<key>=``: :class:`~evalkit.propagate.datasets.FrameGeometry`."""

    rule: Optional[str] = None
    size: Optional[List[int]] = None
    multiple: Optional[int] = None


@dataclass
class GridArgs:
    """``grid.<axis>=[...]``: the values of ``sweep=grid``."""

    queue: Optional[List[int]] = None
    radius: Optional[List[int]] = None
    topk: Optional[List[int]] = None
    temperature: Optional[List[float]] = None


GROUPS = {"backbone": BackboneArgs, "frame": FrameArgs, "grid": GridArgs}


def build_config(args: list[str]) -> Any:
    """The :class:`~evalkit.propagate.run.PropagateConfig` of the command line, every value checked.

    Raises:
        UsageError: a missing required key or a malformed argument; UnknownKeyError: a misspelt key;
        ValueRangeError: a bad value; UnknownNameError: an unknown backbone, dataset or preset.
    """
    from evalkit.arguments import parse_key_values
    from evalkit.backbones import backbone_entry
    from evalkit.propagate.datasets import DATASETS, FrameGeometry
    from evalkit.propagate.run import PropagateConfig
    from evalkit.propagate.settings import KnnSettings, preset

    split: dict[str, list[str]] = {g: [] for g in GROUPS}
    top = []
    for tok in args:
        key = tok.split("=", 1)[0].lstrip("+")
        group, dot, rest = key.partition(".")
        if dot and group in GROUPS:
            split[group].append(tok.lstrip("+")[len(group) + 1:])
        elif dot:
            raise UnknownKeyError(key, detail="only backbone.*, frame.* and grid.* have sub-keys; "
                                              "python -m evalkit propagate --help")
        else:
            top.append(tok)
    opts = parse_key_values(top, PropagateArgs, "propagate")
    groups = {g: parse_key_values(toks, GROUPS[g], f"propagate {g}.*") for g, toks in split.items()}
    missing = [k for k in ("backbone", "dataset", "data_root") if not getattr(opts, k)]
    if missing:
        raise UsageError(f"propagate needs {', '.join(f'{k}=' for k in missing)}; e.g. python -m evalkit propagate "
                         f"backbone=random_vit_s16 backbone.weights=random dataset=davis data_root=<DAVIS folder>")
    backbone_entry(opts.backbone)  # an unknown name lists the known ones
    if opts.dataset not in DATASETS:
        from evalkit.errors import UnknownNameError

        raise UnknownNameError("dataset", opts.dataset, sorted(DATASETS))
    preset(opts.knn, opts.dataset)
    overrides = {k: getattr(opts, k) for k in ("queue", "radius", "topk", "temperature") if getattr(opts, k) is not None}
    KnnSettings(**{**preset(opts.knn, opts.dataset).as_dict(), **overrides}).check()
    fr = groups["frame"]
    frame = None
    if any(getattr(fr, f.name) is not None for f in fields(FrameArgs)):
        base = DATASETS[opts.dataset].geometry
        frame = FrameGeometry(fr.rule or base.rule, tuple(int(v) for v in (fr.size or base.size)),
                              int(fr.multiple or base.multiple)).check()
    bb = groups["backbone"]
    options = {f.name: getattr(bb, f.name) for f in fields(BackboneArgs)
               if f.name != "weights" and getattr(bb, f.name) is not None}
    grid = {f.name: list(getattr(groups["grid"], f.name)) for f in fields(GridArgs)
            if getattr(groups["grid"], f.name) is not None}
    resolved = {**{f.name: getattr(opts, f.name) for f in fields(PropagateArgs)},
                "backbone_options": {"weights": bb.weights, **options}, "frame": frame.as_dict() if frame else None,
                "grid": grid}
    return PropagateConfig(
        backbone=opts.backbone, dataset=opts.dataset, data_root=str(opts.data_root), weights=bb.weights,
        backbone_options=options, split=opts.split, knn=opts.knn, overrides=overrides, sweep=opts.sweep, grid=grid,
        frame=frame, videos=[str(v) for v in opts.videos] if opts.videos else None, max_videos=opts.max_videos,
        results_dir=Path(opts.results_dir), device=opts.device, force=bool(opts.force),
        budget_mib=float(opts.budget_mib), resolved=resolved)


def main(args: list[str]) -> int:
    """``python -m evalkit propagate ...``: exit code 0, or 2 with a one-line error."""
    import sys

    from evalkit.errors import EvalkitError

    if not args or any(a in ("-h", "--help", "help") for a in args):
        print(USAGE)
        return 0
    try:
        cfg = build_config(args)
        cfg.settings()  # the grid's values and the sweep name, before any work
        from evalkit.propagate.run import run_propagation

        run_propagation(cfg)
    except EvalkitError as exc:
        print(f"evalkit: error: {exc}", file=sys.stderr, flush=True)
        return 2
    return 0
