"""Install an example plug-in package for real, into a folder only subprocesses see.

``pip install --no-deps --no-build-isolation --no-index --target <tmp>``: offline, from a copy,
so no build files land in the repository. Each process starts with fresh registries, which
find the plug-in through its entry point; nothing patches a registry. ``python -m evalkit``
commands run in processes forked from the tests' zygote (:mod:`forked_cli`: torch, timm and Hydra
imported, no evalkit module), which put ``PYTHONPATH`` on ``sys.path`` where a fresh interpreter
does; the plug-in's own tests run in a fresh interpreter.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import forked_cli

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TIMEOUT_S = 300


def install_example(name: str, root: Path) -> dict[str, Path]:
    """``examples/<name>`` installed under ``root``: ``{"root", "src", "site"}``."""
    src = root / "src"
    shutil.copytree(EXAMPLES / name, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    site = root / "site"
    pip_install_target(src, site)
    return {"root": root, "src": src, "site": site}


def pip_install_target(src: Path, site: Path) -> None:
    """``pip install --target site src``, offline and without dependencies; asserts it succeeded."""
    env = {**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1", "PIP_NO_INPUT": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
         "--quiet", "--target", str(site), str(src)],
        capture_output=True, text=True, env=env, timeout=TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]


def plugin_env(plugin: dict[str, Path]) -> dict[str, str]:
    """The environment of a process that has the plug-in installed; empty, offline data root."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(PYTHONPATH=str(plugin["site"]), EVALKIT_HOME=str(plugin["root"] / "home"), EVALKIT_OFFLINE="1",
               PYTHONDONTWRITEBYTECODE="1")
    return env


def run(args: list[str], plugin: dict[str, Path], cwd: Path | None = None) -> subprocess.CompletedProcess:
    """``python <args>`` with the plug-in installed; asserts it succeeded."""
    if args[:2] == ["-m", "evalkit"]:
        proc = forked_cli.run(args[2:], cwd=cwd or plugin["root"], env=plugin_env(plugin), timeout=TIMEOUT_S)
    else:
        proc = subprocess.run([sys.executable, *args], capture_output=True, text=True, env=plugin_env(plugin),
                              cwd=cwd or plugin["root"], timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc
