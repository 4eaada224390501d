"""evalkit as users install it: a non-editable install, run from another folder.

A copy of the working tree (tracked and untracked-but-not-ignored files, as a fresh git
repository with one commit and then one uncommitted edit) is built and installed for real
with ``pip install --no-deps --no-build-isolation --no-index --target <tmp>``: offline, from
the copy, so no build files land in the repository. Subprocesses that have only ``<tmp>`` on
their path then

- find the paper's published numbers (the package data ``evalkit.published``) and print a
  paper table from a few records;
- record the commit (and the dirty flag) that the build wrote into the package
  (``evalkit/_build_info.py``), although no git checkout is beside it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from evalkit import _build_hook
from evalkit.records import _git_commit, build_info, git_sha, record_path, write_record
from plugin_helpers import pip_install_target

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 300


def git(cwd: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(cwd), "-c", "user.email=t@example.org", "-c", "user.name=t", *args],
                          capture_output=True, text=True, check=True, timeout=60).stdout.strip()


def copy_tree(dst: Path) -> None:
    """The working tree's files that git would keep (nothing ignored: no .venv, results, builds)."""
    out = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                         capture_output=True, check=True, timeout=60).stdout
    for rel in filter(None, out.decode().split("\0")):
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict[str, object]:
    """evalkit built from a git copy with an uncommitted edit, installed into ``site``."""
    if shutil.which("git") is None:
        pytest.skip("needs git")
    root = tmp_path_factory.mktemp("pkg")
    src = root / "src"
    src.mkdir()
    copy_tree(src)
    git(src, "init", "-q")
    git(src, "add", "-A")
    git(src, "commit", "-q", "-m", "snapshot")
    sha = git(src, "rev-parse", "HEAD")
    with open(src / "README.md", "a") as f:  # a tracked file modified: the build is dirty
        f.write("\nlocal edit\n")
    site = root / "site"
    pip_install_target(src, site)
    return {"root": root, "src": src, "site": site, "sha": sha}


def run_installed(installed: dict, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``python <args>`` with only the installed copy of evalkit importable from it (no checkout)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(PYTHONPATH=str(installed["site"]), EVALKIT_HOME=str(installed["root"] / "home"), EVALKIT_OFFLINE="1",
               PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, cwd=cwd,
                          timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def put(results: Path, task: str, seed: int, success: float) -> None:
    cell = {"suite": "metaworld", "task": task, "camera": "top_cap2", "backbone": "tobo_vit_s16", "protocol": "quick",
            "seed": seed}
    write_record(record_path(results, cell), {
        "cell": cell, "benchmark_id": "metaworld-sim1|cam=top_cap2|render=224x224|protocol=quick",
        "primary_metric": "success", "highest": {"success": success}, "final": {"success": success},
        "evaluations": [{"success": success}], "highest_evaluation": 0,
        "backbone": {"name": "tobo_vit_s16", "arch": "vit_small_patch16_224", "weights_sha256": "0" * 64},
        "policy": {"name": "mlp"}, "config": {"protocol": {"name": "quick", "seeds": [0, 1, 2]}, "suite": {}},
    })


def test_installed_report_finds_the_published_numbers(installed, tmp_path):
    res = tmp_path / "results"
    for seed in range(3):
        put(res, "hammer", seed, 0.6 + 0.1 * seed)
    elsewhere = tmp_path / "elsewhere"  # not the checkout, not the install
    elsewhere.mkdir()
    where = run_installed(installed, "-c", "import evalkit.report as r; print(r.__file__); print(r.PAPER_DIR)",
                          cwd=elsewhere).stdout.splitlines()
    assert where[0].startswith(str(installed["site"])), where  # the installed copy, not the checkout
    out = run_installed(installed, "-m", "evalkit", "report", f"results_dir={res}", "out=none", cwd=elsewhere).stdout
    assert "no published numbers" not in out, out
    assert "### tab:cortexbench:" in out and "### tab:comp_robot_models:" in out, out
    line = next(ln for ln in out.splitlines() if ln.startswith("| MetaWorld |"))
    assert "87.8 ± 4.6" in line and "70.0 ± 24.8 (n=3)‡" in line, line  # ToBo's published number, and ours


def test_installed_package_records_the_commit_it_was_built_from(installed, tmp_path):
    stamped = (installed["site"] / "evalkit" / "_build_info.py").read_text()
    assert repr(installed["sha"]) in stamped and "DIRTY: bool | None = True" in stamped, stamped
    assert (installed["src"] / "evalkit" / "_build_info.py").read_text() == (
        ROOT / "evalkit" / "_build_info.py").read_text()  # the source file is never rewritten
    out = run_installed(installed, "-c", "import json; from evalkit.records import build_info, git_sha; "
                        "print(json.dumps([git_sha(), build_info()]))", cwd=tmp_path).stdout
    sha, info = json.loads(out.splitlines()[-1])
    assert sha == installed["sha"] + "+dirty"
    assert info == {"commit": installed["sha"], "dirty": True, "from": "build"}


def test_build_hook_stamps_a_clean_checkout_and_leaves_others_alone(tmp_path):
    if shutil.which("git") is None:
        pytest.skip("needs git")
    repo = tmp_path / "repo"
    (repo / "evalkit").mkdir(parents=True)
    (repo / "evalkit" / "x.py").write_text("x = 1\n")
    git(repo, "init", "-q")
    git(repo, "add", "-A")
    git(repo, "commit", "-q", "-m", "one")
    built = tmp_path / "_build_info.py"
    built.write_text("COMMIT = None\nDIRTY = None\n")
    assert _build_hook.stamp(str(built), str(repo))
    ns: dict = {}
    exec(built.read_text(), ns)
    assert ns["COMMIT"] == git(repo, "rev-parse", "HEAD") and ns["DIRTY"] is False
    # a folder inside a repository is not that repository's checkout (a venv or an unpacked sdist in it)
    (repo / "sub").mkdir()
    built.write_text("COMMIT = None\nDIRTY = None\n")
    assert not _build_hook.stamp(str(built), str(repo / "sub"))
    assert _git_commit(repo / "sub") is None and _git_commit(repo)[0] == ns["COMMIT"]
    assert built.read_text() == "COMMIT = None\nDIRTY = None\n"


def test_source_checkout_asks_git():
    info = build_info()
    if info["from"] is None:
        pytest.skip("evalkit here is neither a git checkout nor a stamped build")
    assert info["from"] == "git" and len(info["commit"]) == 40
    assert git_sha() == info["commit"] + ("+dirty" if info["dirty"] else "")


def test_editable_build_still_works_and_is_not_stamped(tmp_path):
    """What scripts/setup.sh does (``pip install -e``), through the backend's PEP 660 hook, offline."""
    src = tmp_path / "src"
    src.mkdir()
    copy_tree(src)
    out = tmp_path / "wheel"
    out.mkdir()
    code = ("import sys; from setuptools import build_meta as b; "
            "print(b.build_editable(sys.argv[1]))")
    proc = subprocess.run([sys.executable, "-c", code, str(out)], cwd=src, capture_output=True, text=True,
                          timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (out / proc.stdout.strip().splitlines()[-1]).name.startswith("evalkit-")
    assert (src / "evalkit" / "_build_info.py").read_text() == (ROOT / "evalkit" / "_build_info.py").read_text()


def test_no_package_data_lives_where_outputs_go():
    """``rm -rf results`` (clearing outputs) must not break ``pip install -e .``."""
    import tomllib

    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    for package, folder in setuptools["package-dir"].items():
        assert not folder.startswith("results"), (package, folder)
        assert (ROOT / folder).is_dir(), (package, folder)
    assert sorted(p.name for p in (ROOT / "evalkit" / "published").glob("*.csv"))  # the paper's numbers
