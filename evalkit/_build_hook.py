"""Build step (setuptools ``cmdclass``, see pyproject.toml): stamp the commit into the package.

A non-editable install has no git checkout beside it, so its run records could not say
which code made them. When a wheel is built (``build_py``) or an sdist is made, the
built copy of ``evalkit/_build_info.py`` is rewritten with the commit of the source tree
and whether it had uncommitted changes to tracked files; the source file itself is never
touched. Without git, or outside a checkout (a wheel built from an sdist), the file is left
as it is. An editable install needs no stamp: it runs the checkout, and evalkit asks git.

Loaded by setuptools at build time from this file alone: it imports nothing of evalkit.
"""

from __future__ import annotations

import os
import subprocess

from setuptools.command.build_py import build_py as _build_py
from setuptools.command.sdist import sdist as _sdist

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TARGET = os.path.join("evalkit", "_build_info.py")


def source_commit(root: str = ROOT) -> tuple[str, bool] | None:
    """``(commit, dirty)`` of the git checkout whose top level is ``root``, else ``None``."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", root, *args], capture_output=True, text=True, timeout=10,
                              check=True).stdout.strip()

    try:
        top = git("rev-parse", "--show-toplevel")
        if os.path.realpath(top) != os.path.realpath(root):
            return None
        return git("rev-parse", "HEAD"), bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None


def stamp(path: str, root: str = ROOT) -> bool:
    """Rewrite the built ``_build_info.py`` at ``path`` with the source commit; ``False`` if unknown."""
    found = source_commit(root)
    if not found or not os.path.isfile(path):
        return False
    sha, dirty = found
    text = (f'"""The commit evalkit was built from (written by evalkit/_build_hook.py at build time)."""\n\n'
            f"COMMIT: str | None = {sha!r}\nDIRTY: bool | None = {dirty!r}\n")
    os.unlink(path)  # the build copy may be a hard link to the source file
    with open(path, "w") as f:
        f.write(text)
    return True


class BuildPy(_build_py):
    """``build_py`` that stamps the commit into the built package (not in editable mode)."""

    def run(self) -> None:
        super().run()
        if not getattr(self, "editable_mode", False):
            stamp(os.path.join(self.build_lib, TARGET))


class SDist(_sdist):
    """``sdist`` that stamps the commit into the release tree, so wheels built from it keep it."""

    def make_release_tree(self, base_dir: str, files: list[str]) -> None:
        super().make_release_tree(base_dir, files)
        stamp(os.path.join(base_dir, TARGET))
