"""Helpers shared by the sweep, launcher and report tests: the shrunk real config, a runner.

The shrunk config is a real MetaWorld run made small (the first 50 steps of 1 demo, 1 episode of 20
steps, 1 epoch, 64x64 renders, the tiny random backbone). Test modules share one ``EVALKIT_HOME`` per
pytest session, so the demo, its frames and embeddings are made once.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path
from typing import Any

import forked_cli

SHRUNK = [
    "backbone=tiny_test", "suite=metaworld", "task=button-press-topdown", "protocol=quick",
    "protocol.demos=1", "protocol.eval.episodes=1", "protocol.train.length=1", "protocol.train.eval_every=1",
    "protocol.train.eval_offset=0", "protocol.eval.max_steps=20", "protocol.demo_max_steps=50", "render.width=64", "render.height=64",
]


def shared_home(tmp_path_factory: Any) -> Path:
    """One ``EVALKIT_HOME`` for the whole pytest session (caches are safe to share)."""
    home = tmp_path_factory.getbasetemp() / "evalkit_home_shared"
    home.mkdir(exist_ok=True)
    return home


def env_for(home: Path, **extra: str) -> dict[str, str]:
    """The environment of an evalkit subprocess."""
    return {**os.environ, "EVALKIT_HOME": str(home), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
            "PYTHONUNBUFFERED": "1", **extra}


def run_evalkit(*args: str, home: Path, cwd: Path, timeout: float = 600, **env: str) -> subprocess.CompletedProcess:
    """Run ``python -m evalkit <args>`` to completion in a process of its own (forked with torch, timm and
    Hydra imported: :mod:`forked_cli`) and capture its output."""
    return forked_cli.run(list(args), cwd=cwd, env=env_for(home, **env), timeout=timeout)


def start_evalkit(*args: str, home: Path, cwd: Path, **env: str) -> forked_cli.ForkedProcess:
    """Start ``python -m evalkit <args>`` in a session of its own (``proc.killpg(sig)`` stops it
    and everything it started)."""
    return forked_cli.popen(list(args), cwd=cwd, env=env_for(home, **env))


def records(results: Path) -> list[Path]:
    """Record files under ``<results>/runs``."""
    runs = results / "runs"
    return sorted(p for p in runs.glob("*.json") if not p.name.startswith(".")) if runs.exists() else []


def load(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())
