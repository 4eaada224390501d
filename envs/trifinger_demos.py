"""CortexBench's own TriFinger demonstration files
(``trifinger-demos/<reach|move>/demo-XXXX/dts-0p4/downsample.pth``), read as external demos."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from evalkit.envs.trifinger import CAMERAS, TASKS, TRAJ_SCALE
from evalkit.errors import EvalkitError

log = logging.getLogger(__name__)


CORTEXBENCH_TASK_FOLDERS = {"reach_cube": "reach", "move_cube": "move"}
"""evalkit task -> folder of CortexBench's demo archive (``trifinger-demos/<folder>/demo-XXXX/``)."""


def _find_demo_files(root: Path, task: str) -> list[Path]:
    folder = CORTEXBENCH_TASK_FOLDERS[task]
    root = Path(root).expanduser()
    for base in (root / "trifinger-demos" / folder, root / folder, root):
        files = sorted(base.glob("demo-*/*/downsample.pth")) or sorted(base.glob("demo-*/downsample.pth"))
        if files:
            return files
    raise EvalkitError(f"no CortexBench TriFinger demos for {task} under {root} (expected "
                       f"trifinger-demos/{folder}/demo-XXXX/dts-0p4/downsample.pth)")


def _load_pth(path: Path) -> dict[str, Any]:
    """``torch.load`` of a demo dict of NumPy arrays, allowing only NumPy's array types."""
    import torch

    try:
        from numpy._core.multiarray import _reconstruct  # numpy 2
    except ImportError:  # numpy 1
        from numpy.core.multiarray import _reconstruct
    # Files written under NumPy 1 name ``numpy.core.multiarray._reconstruct``.
    safe: list[Any] = [np.ndarray, np.dtype, _reconstruct, (_reconstruct, "numpy.core.multiarray._reconstruct")]
    safe += [type(np.dtype(t)) for t in ("float32", "float64", "int32", "int64", "uint8", "bool")]
    with torch.serialization.safe_globals(safe):
        data = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(data, dict):
        raise EvalkitError(f"{path}: expected a dict of trajectories, got {type(data).__name__}")
    return data


def load_cortexbench_demos(root: Path, task: str, camera: str = "image_60") -> Any:
    """Read CortexBench's TriFinger demos: ``<root>/trifinger-demos/<reach|move>/demo-XXXX/dts-0p4/downsample.pth``.

    Each file is a dict of per-step arrays (CortexBench's ``downsample.pth``): ``ft_pos_cur``
    (``[T, 9]``, m), ``delta_ftpos`` (``[T, 9]``, m), ``image_60`` / ``image_180`` /
    ``image_300`` (``[T, H, W, 3]`` uint8), ``o_pos_cur`` and more. As CortexBench's
    ``BCFinetuneDataset`` does, the first ``T - 1`` steps become samples: proprioception
    ``ft_pos_cur * 100``, action ``delta_ftpos * 100`` (the first 3 entries for reach_cube),
    and the last image is the goal image (kept as ``goal_frame``). Files load with
    ``torch.load(weights_only=True)`` allowing NumPy arrays only.

    Returns:
        An :class:`evalkit.external_demos.ExternalDemoSet` (source ``cortexbench-trifinger``)
        whose episodes carry a ``goal_frame`` attribute.
    """
    import hashlib

    from evalkit.external_demos import ExternalDemoSet, ExternalEpisode

    if task not in CORTEXBENCH_TASK_FOLDERS:
        raise EvalkitError(f"unknown trifinger task {task!r}")
    if camera not in CAMERAS:
        raise EvalkitError(f"unknown trifinger camera {camera!r}; choose one of: {', '.join(CAMERAS)}")
    files = _find_demo_files(root, task)
    adim = 3 * TASKS[task].fingers
    h = hashlib.sha256()
    episodes = []
    for i, path in enumerate(files):
        d = _load_pth(path)
        missing = [k for k in ("ft_pos_cur", "delta_ftpos", camera) if k not in d]
        if missing:
            raise EvalkitError(f"{path}: lacks {', '.join(missing)}")
        ft = np.asarray(d["ft_pos_cur"], dtype=np.float32)
        act = np.asarray(d["delta_ftpos"], dtype=np.float32)
        img = np.asarray(d[camera])
        if img.ndim != 4 or img.shape[-1] != 3:
            raise EvalkitError(f"{path}: {camera} has shape {img.shape}, expected [T, H, W, 3]")
        if not (len(ft) == len(act) == len(img)) or len(ft) < 2:
            raise EvalkitError(f"{path}: {len(ft)} fingertip rows, {len(act)} actions, {len(img)} images")
        if img.dtype != np.uint8:
            img = np.clip(img, 0, 255).astype(np.uint8)
        episodes.append(ExternalEpisode(np.ascontiguousarray(img[:-1]), TRAJ_SCALE * ft[:-1, :9],
                                        TRAJ_SCALE * act[:-1, :adim], i, goal_frame=np.ascontiguousarray(img[-1])))
        h.update(path.read_bytes())
    log.info("read %d CortexBench TriFinger demos for %s from %s", len(episodes), task, root)
    return ExternalDemoSet("cortexbench-trifinger", Path(root), h.hexdigest(), episodes, len(episodes))
