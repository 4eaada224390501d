"""Video label propagation: DAVIS-2017, VIP and JHMDB with the k-NN protocol on frozen patch features.

Modules, one job each: :mod:`~evalkit.propagate.settings` (queue, radius, top-k, temperature; the
presets of the released evaluation codes; the grid), :mod:`~evalkit.propagate.knn` (the
propagation), :mod:`~evalkit.propagate.metrics` (J, F, mIoU, PCK), :mod:`~evalkit.propagate.datasets`
(the official layouts, one class per benchmark), :mod:`~evalkit.propagate.features` (per-video
patch features cached under ``EVALKIT_HOME``), :mod:`~evalkit.propagate.run` (one run and its
records) and :mod:`~evalkit.propagate.cli` (``python -m evalkit propagate``).
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_EXPORTS = {
    "DATASETS": "datasets", "FrameGeometry": "datasets", "PropagationDataset": "datasets", "Video": "datasets",
    "make_dataset": "datasets", "propagate": "knn", "to_label_map": "knn", "GRID": "settings",
    "PRESETS": "settings", "KnnSettings": "settings", "grid_settings": "settings", "preset": "settings",
}
"""Names importable from the package, each from its module on first use (``propagate --help`` imports no torch)."""


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(f"evalkit.propagate.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'evalkit.propagate' has no attribute {name!r}")
