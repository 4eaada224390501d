"""The k-NN propagation settings: the four numbers of the protocol, the published presets and the grid.

A setting is ``queue`` (m: the preceding frames used as context, beside the first frame),
``radius`` (r: source patches lie within ``r`` patches of the target patch along each axis;
0: no restriction), ``topk`` (k: neighbours kept per target patch) and ``temperature`` (the
softmax temperature over the k affinities). The presets are the argument defaults of the
evaluation code each method released (docs/protocols.md, "Video label propagation", cites the
files and lines); the grid spans them, since the paper states that it searched a grid per method
but not which one.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Iterable

from evalkit.errors import UnknownNameError, ValueRangeError


@dataclass(frozen=True)
class KnnSettings:
    """One setting of the k-NN label propagation (see the module docstring)."""

    queue: int = 30
    radius: int = 30
    topk: int = 7
    temperature: float = 0.1

    def check(self) -> "KnnSettings":
        """Raise :class:`~evalkit.errors.ValueRangeError` naming the first bad value; returns self."""
        for key, low in (("queue", 0), ("radius", 0), ("topk", 1)):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ValueRangeError(key, v, f"an integer >= {low}")
        t = self.temperature
        if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t) or t <= 0:
            raise ValueRangeError("temperature", t, "a number > 0")
        return self

    def tag(self) -> str:
        """``m30-r30-k7-t0.1``: the setting in a file name or a table cell."""
        return f"m{self.queue}-r{self.radius}-k{self.topk}-t{self.temperature:g}"

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


PRESETS: dict[str, dict[str, KnnSettings]] = {
    # facebookresearch/dino eval_video_segmentation.py: --n_last_frames 7, --size_mask_neighborhood 12,
    # --topk 5 (lines 260-263); the temperature 0.1 is written into the affinity (line 129)
    "dino": {d: KnnSettings(7, 12, 5, 0.1) for d in ("davis", "vip", "jhmdb")},
    # huiwon-jang/RSP eval_video_segmentation_davis.py: n_last_frames 30, size_mask_neighborhood 30, topk 7,
    # temperature 0.1 (lines 279-284; README.md's DAVIS command passes the same). RSP released no VIP or
    # JHMDB code; its defaults are used there too.
    "rsp": {d: KnnSettings(30, 30, 7, 0.1) for d in ("davis", "vip", "jhmdb")},
    # alexandre-eymael/CropMAE downstreams/propagation/util.py lines 28-46 (per dataset); CropMAE's code
    # restricts sources to a Euclidean radius and leaves the first frame unrestricted, this module applies
    # DINO's square window to every context frame (docs/label-propagation.md)
    "cropmae": {"davis": KnnSettings(20, 20, 7, 0.7), "jhmdb": KnnSettings(20, 20, 7, 0.7),
                "vip": KnnSettings(20, 20, 10, 0.7)},
}
"""``knn=<preset>``: the settings of each released evaluation code, per dataset."""

DEFAULT_PRESET = "rsp"
"""The paper follows RSP's evaluation protocol (tobo-paper.tex, "Implementation details")."""

GRID: dict[str, tuple[Any, ...]] = {
    "queue": (7, 20, 30),
    "radius": (12, 20, 30),
    "topk": (5, 7, 10),
    "temperature": (0.1, 0.7),
}
"""``sweep=grid``'s default grid: every value of the presets above (the paper does not list its grid)."""


def preset(name: str, dataset: str) -> KnnSettings:
    """The settings of ``knn=<name>`` for ``dataset``.

    Raises:
        UnknownNameError: an unknown preset.
    """
    if name not in PRESETS:
        raise UnknownNameError("knn preset", name, sorted(PRESETS))
    return PRESETS[name][dataset]


def grid_settings(values: dict[str, Iterable[Any]] | None = None) -> list[KnnSettings]:
    """Every combination of the grid's values (``values`` replaces axes of :data:`GRID`), each checked."""
    axes = {**GRID, **{k: tuple(v) for k, v in (values or {}).items() if v is not None}}
    out = [KnnSettings()]
    for key in ("queue", "radius", "topk", "temperature"):
        if not axes[key]:
            raise ValueRangeError(f"grid.{key}", list(axes[key]), "a non-empty list")
        out = [KnnSettings(**{**s.as_dict(), key: v}) for s in out for v in axes[key]]
    return [s.check() for s in out]
