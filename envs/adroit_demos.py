"""CortexBench's Adroit demo pickles (``adroit-expert-v1.0/<task>-v0.pickle``), read as external demos."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from evalkit.envs.adroit import TASKS
from evalkit.errors import EvalkitError

log = logging.getLogger(__name__)


def _external_classes() -> tuple[type, type]:
    from evalkit.external_demos import ExternalDemoSet, ExternalEpisode

    return ExternalDemoSet, ExternalEpisode


def cortexbench_pickle_path(root: Path, task: str) -> Path:
    """``root`` itself if it is a file, else ``<root>/<task>-v0.pickle`` or ``<root>/<task>.pickle``."""
    from evalkit.external_demos import demo_file

    return demo_file(root, (TASKS[task].original, task), f"CortexBench demo file for adroit task {task!r}")


def load_cortexbench_demos(root: Path, task: str, camera: str) -> Any:
    """Read CortexBench's Adroit demo pickle of ``task`` (``adroit-expert-v1.0/<task>-v0.pickle``).

    Each path is a dict with ``images`` (``[T, H, W, 3]`` uint8, upright: the old wrapper
    flipped mujoco-py's frames), ``actions`` (``[T, A]``), ``rewards``, ``env_infos`` (a dict of
    per-step arrays; ``proprio`` ``[T, P]`` is what CortexBench trains on) and
    ``init_state_dict`` (kept on each episode as ``init_state_dict``; an env started from it
    with :meth:`AdroitTaskEnv.set_init_state_dict` is at the path's first state).

    Unpickling runs code from the file: load only files from a source you trust.

    Raises:
        EvalkitError: missing file, wrong layout, inconsistent lengths or dimensions, or a
            camera other than ``vil_camera`` (the camera CortexBench's Adroit frames come from).
    """
    if camera != "vil_camera":
        raise EvalkitError(f"CortexBench's Adroit demo frames come from vil_camera, not {camera!r}")
    from evalkit.external_demos import read_cortexbench_paths
    from evalkit.fileio import sha256_file

    ExternalDemoSet, ExternalEpisode = _external_classes()
    info = TASKS[task]
    path = cortexbench_pickle_path(root, task)
    paths = read_cortexbench_paths(path, ("images", "actions", "rewards", "env_infos", "init_state_dict"))
    episodes = []
    for i, p in enumerate(paths):
        images = np.asarray(p["images"])
        actions = np.asarray(p["actions"], dtype=np.float32)
        infos = p["env_infos"]
        if "proprio" in infos:
            proprio = np.asarray(infos["proprio"], dtype=np.float32)
        elif "observations" in p:
            proprio = np.asarray(p["observations"], dtype=np.float32)[:, :info.proprio_dim]
        else:
            raise EvalkitError(f"{path}: path {i} has no env_infos['proprio'] and no observations")
        if images.ndim != 4 or images.shape[-1] != 3:
            raise EvalkitError(f"{path}: path {i} images have shape {images.shape}, expected [T, H, W, 3]")
        if actions.ndim != 2 or actions.shape[1] != info.action_dim:
            raise EvalkitError(f"{path}: path {i} actions have shape {actions.shape}, expected [T, {info.action_dim}]")
        if proprio.ndim != 2 or proprio.shape[1] != info.proprio_dim:
            raise EvalkitError(f"{path}: path {i} proprio has shape {proprio.shape}, expected [T, {info.proprio_dim}]")
        if not (len(images) == len(actions) == len(proprio) == len(p["rewards"])):
            raise EvalkitError(f"{path}: path {i} has {len(images)} images, {len(actions)} actions, "
                               f"{len(proprio)} proprio rows, {len(p['rewards'])} rewards")
        init = p["init_state_dict"]
        lacking = [k for k in info.init_state_keys if k not in init]
        if lacking:
            raise EvalkitError(f"{path}: path {i} init_state_dict lacks {', '.join(lacking)}")
        if images.dtype != np.uint8:
            images = np.clip(images, 0, 255).astype(np.uint8)
        ep = ExternalEpisode(np.ascontiguousarray(images), proprio.copy(), actions, i,
                             init_state_dict={k: np.asarray(v) for k, v in init.items()},
                             rewards=np.asarray(p["rewards"], dtype=np.float64))
        episodes.append(ep)
    sha = sha256_file(path)
    log.info("read %d CortexBench Adroit demo paths from %s (sha256 %s)", len(episodes), path, sha[:12])
    return ExternalDemoSet("cortexbench-adroit", path, sha, episodes, len(episodes))
