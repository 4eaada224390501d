"""The documentation's code runs as written: docs/adding-a-backbone.md's Python blocks, in order,
are a complete plug-in module; the page points at nothing outside the repository."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "adding-a-backbone.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_adding_a_backbone_runs_as_written(tmp_path):
    blocks = python_blocks(PAGE.read_text())
    assert len(blocks) >= 5
    script = "\n\n".join(blocks) + (
        "\n\nassert evalkit.create_backbone('example_resnet18', weights='random').embed(frames_uint8).shape"
        " == (2, 512)\nprint('ok')\n")
    # a fresh process: the page registers example_resnet18, which this test process must not know
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path,
                         env={"EVALKIT_HOME": str(tmp_path / "home"), "PATH": "/usr/bin:/bin"}, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "torch.Size([2, 512])" in out.stdout and out.stdout.rstrip().endswith("ok")


def test_docs_point_at_nothing_outside_the_repository():
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = page.read_text()
        assert "../shared" not in text and "PROTOCOL.md" not in text, page.name
