"""Security and data-loss defects of issue 15: nothing written or read outside its root, nothing
of the user's deleted, strict JSON, writability checked up front, a read-only cache still read,
clear one-line weights errors, files created with the umask's mode."""

from __future__ import annotations

import json
import os
import pickle
import socket
import stat
import subprocess
import sys
import tempfile
import textwrap
import time
import warnings
from pathlib import Path

import pytest

from evalkit.errors import CheckpointError, EvalkitError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def home(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path / "home"))
    monkeypatch.delenv("EVALKIT_OFFLINE", raising=False)
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    return tmp_path / "home"


def _files_outside(tmp_path: Path, home: Path) -> list[Path]:
    return sorted(p for p in tmp_path.rglob("*") if p.is_file() and home not in p.parents
                  and "served" not in p.relative_to(tmp_path).parts)


# ---- 1. path traversal -----------------------------------------------------------------------------

UP = "../" * 6  # from home/weights/hf/o/n/main/ up to tmp_path


@pytest.mark.parametrize("uri", [
    f"hf://o/n/{UP}outside/x.txt",  # the file part
    f"hf://o/n@main/{UP}outside/x.txt",
    "hf://o/n/sub/../../x.txt",
    "hf://../../outside/x.txt",  # owner and name
    "hf://o/../outside/x.txt",
    "hf://o/n@../../../../../../outside/x.txt",  # revision
    "hf://o/n@..%2f../x.txt",
    "hf://o/n/./x.txt",
])
def test_hf_uri_cannot_lead_outside_the_weights_folder(uri, server, home, tmp_path, monkeypatch):
    from evalkit.backbones.sources import local_path, resolve_weights

    served, base = server
    (served / "outside").mkdir()
    (served / "outside" / "x.txt").write_bytes(b"from the hub")
    monkeypatch.setenv("HF_ENDPOINT", base)
    with pytest.raises(CheckpointError, match=r"^bad weights URI") as exc:
        resolve_weights(uri)
    assert "\n" not in str(exc.value)
    with pytest.raises(CheckpointError):
        local_path(uri)
    assert _files_outside(tmp_path, home) == []  # no x.txt, no x.txt.sha256 beside it


def test_offline_hf_uri_does_not_read_a_local_file_outside_the_root(home, tmp_path, monkeypatch):
    from evalkit.backbones.sources import resolve_weights

    secret = tmp_path / "outside" / "x.txt"
    secret.parent.mkdir()
    secret.write_bytes(b"the user's file")
    monkeypatch.setenv("EVALKIT_OFFLINE", "1")
    with pytest.raises(CheckpointError, match="bad weights URI"):
        resolve_weights(f"hf://o/n/{UP}outside/x.txt")  # before: returned the user's file as 'hf://...'


def test_hf_names_and_revisions_that_are_valid_still_work(home):
    from evalkit.backbones.sources import local_path

    w = home / "weights" / "hf"
    assert local_path("hf://facebook/vit-mae.base@v1.0/sub/model.safetensors") == \
        w / "facebook" / "vit-mae.base" / "v1.0" / "sub" / "model.safetensors"
    assert local_path("hf://o/n@0123abc/f.bin") == w / "o" / "n" / "0123abc" / "f.bin"


@pytest.mark.parametrize("url", ["https://../x.pth", "https://.../x.pth", "https:///x.pth"])
def test_url_host_cannot_lead_outside(url, home):
    from evalkit.backbones.sources import local_path

    with pytest.raises(CheckpointError, match="bad weights URL"):
        local_path(url)


def test_url_credentials_are_not_part_of_the_cache_path(home):
    from evalkit.backbones.sources import local_path

    p = local_path("https://user:secret@example.org:8443/a/../b/w.pth")
    assert p == home / "weights" / "url" / "example.org_8443" / "a" / "b" / "w.pth"
    assert "secret" not in str(p)


def test_inside_refuses_escapes_and_keeps_normal_paths(tmp_path):
    from evalkit.paths import PathEscapeError, inside

    root = tmp_path / "root"
    root.mkdir()
    assert inside(root, "a", "b/c.npy") == root / "a" / "b" / "c.npy"
    assert inside(root, "./a", "", "b") == root / "a" / "b"
    for bad in (["..", "x"], ["a/../../x"], ["/etc/passwd"], ["~/x"], ["a\x00b"]):
        with pytest.raises(PathEscapeError) as exc:
            inside(root, *bad, what="task name")
        assert str(exc.value).startswith("refusing task name") and "\n" not in str(exc.value)
    (root / "link").symlink_to(tmp_path)  # a symlink inside the root that points out of it
    with pytest.raises(PathEscapeError, match="outside"):
        inside(root, "link", "x")
    linked_root = tmp_path / "alias"
    linked_root.symlink_to(root)  # the root itself may be a symlink
    assert inside(linked_root, "a") == linked_root / "a"


def test_subdir_refuses_task_and_camera_names_that_escape(home):
    from evalkit.paths import PathEscapeError, subdir

    assert subdir("frames", "metaworld", "hammer", "corner") == home / "frames" / "metaworld" / "hammer" / "corner"
    with pytest.raises(PathEscapeError):
        subdir("frames", "metaworld", "../../../../x", "corner")
    assert not (home.parent / "x").exists()


# ---- 2. the user's temporary files are never removed ----------------------------------------------


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_clean_stale_tmp_never_touches_the_users_tmp_files(tmp_path):
    from evalkit.fileio import host_tag
    from evalkit.sweep import clean_stale_tmp

    old = time.time() - 3600
    user = [tmp_path / "p" / ".thesis.tmp", tmp_path / "runs" / ".a.json.abc.tmp", tmp_path / ".evalkit-tmp-notes.tmp",
            tmp_path / f".evalkit-tmp-{_dead_pid()}@{host_tag()}.tmp"]  # almost evalkit's name, but not its format
    orphan = tmp_path / "deep" / f".evalkit-tmp-{_dead_pid()}@{host_tag()}+k2j4_a+x.npy.tmp"
    for p in (*user, orphan):
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"the user's work")
        os.utime(p, (old, old))
    removed = clean_stale_tmp([tmp_path])  # before: every unlocked .*.tmp went
    assert removed == [orphan] and not orphan.exists()
    assert all(p.read_bytes() == b"the user's work" for p in user)


def test_clean_stale_tmp_removes_only_files_whose_writer_is_gone(tmp_path):
    import fcntl

    from evalkit.fileio import host_tag
    from evalkit.sweep import clean_stale_tmp

    me = host_tag()
    live = tmp_path / f".evalkit-tmp-{os.getpid()}@{me}+aaaa+live.npy.tmp"  # this process: alive
    dead = tmp_path / f".evalkit-tmp-{_dead_pid()}@{me}+bbbb+dead.npy.tmp"
    young = tmp_path / f".evalkit-tmp-{_dead_pid()}@{me}+cccc+young.npy.tmp"
    other_locked = tmp_path / ".evalkit-tmp-1@elsewhere.example+dddd+held.npy.tmp"
    other_free = tmp_path / ".evalkit-tmp-1@elsewhere.example+eeee+free.npy.tmp"
    old = time.time() - 60
    for p in (live, dead, young, other_locked, other_free):
        p.write_bytes(b"partial")
        if p is not young:
            os.utime(p, (old, old))
    target = tmp_path / "link-target.tmp"
    target.write_bytes(b"not a tmp")
    link = tmp_path / f".evalkit-tmp-{_dead_pid()}@{me}+ffff+link.tmp"
    link.symlink_to(target)
    with open(other_locked, "rb") as f:  # a writer on another host holds it (a shared filesystem)
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        removed = clean_stale_tmp([tmp_path])
    assert sorted(removed) == sorted([dead, other_free])
    assert live.exists() and young.exists() and other_locked.exists() and link.is_symlink() and target.exists()


def test_atomic_writers_name_their_tmp_files_so_clean_stale_tmp_knows_them(tmp_path, monkeypatch):
    """A writer killed mid-write leaves a file clean_stale_tmp recognises (and nothing it does not)."""
    from evalkit import fileio
    from evalkit.fileio import host_tag, tmp_owner

    seen = []
    real_replace = os.replace

    def spy(src, dst):
        seen.append(Path(src).name)
        return real_replace(src, dst)

    monkeypatch.setattr(fileio.os, "replace", spy)
    fileio.atomic_write_json(tmp_path / "r.json", {"a": 1})
    assert len(seen) == 1 and seen[0].startswith(".evalkit-tmp-") and tmp_owner(seen[0]) == (os.getpid(), host_tag())


@pytest.mark.slow
def test_a_failed_run_removes_none_of_the_users_files(tmp_path):
    """The issue's command: a run that fails on its weights leaves the user's .thesis.tmp alone."""
    home = tmp_path / "H"
    thesis = home / "p" / ".thesis.tmp"
    thesis.parent.mkdir(parents=True)
    thesis.write_text("x\n")
    old = time.time() - 3600
    os.utime(thesis, (old, old))
    env = {**os.environ, "EVALKIT_HOME": str(home)}
    p = subprocess.run([sys.executable, "-m", "evalkit", "run", "backbone=mae", "backbone.weights=/nonexistent.pth",
                        "suite=metaworld", "task=button-press-topdown", "protocol=quick",
                        f"results_dir={tmp_path / 'res'}"], env=env, capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
    assert p.returncode != 0
    assert thesis.read_text() == "x\n" and "removed" not in p.stdout + p.stderr


# ---- 5. strict JSON, writability, a read-only cache ----------------------------------------------


def test_atomic_write_json_is_strict_and_names_the_non_finite_value(tmp_path):
    import numpy as np

    from evalkit.fileio import NonFiniteError, atomic_write_json

    path = tmp_path / "record.json"
    atomic_write_json(path, {"ok": 1})
    for bad, where in (({"metrics": {"success": [1.0, float("nan")]}}, r"metrics\.success\[1\] is nan"),
                       ({"x": np.float32("inf")}, r"x is inf"), ({"a": np.array([0.0, -np.inf])}, r"a\[1\] is -inf")):
        with pytest.raises(NonFiniteError, match=where) as exc:
            atomic_write_json(path, bad)
        assert isinstance(exc.value, EvalkitError) and str(path) in str(exc.value)
    assert json.loads(path.read_text()) == {"ok": 1}  # the old record stays; no NaN literal written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json"]


def test_check_writable_refuses_a_file_in_one_line(tmp_path):
    from evalkit.paths import NotWritableError, check_writable

    f = tmp_path / "results"
    f.write_text("I am a file")
    for target in (f, f / "runs"):
        with pytest.raises(NotWritableError, match="results_dir .* is not a folder") as exc:
            check_writable(target, "results_dir")
        assert "\n" not in str(exc.value) and isinstance(exc.value, EvalkitError)
    assert check_writable(tmp_path / "new" / "dir", "results_dir") is True and (tmp_path / "new" / "dir").is_dir()
    assert [p.name for p in (tmp_path / "new" / "dir").iterdir()] == []  # the probe is gone


def _drop_file_rights() -> None:
    """In the child: as root, give up the capabilities that bypass file modes (DAC_OVERRIDE, DAC_READ_SEARCH, FOWNER).

    Dropped from the bounding set before ``exec``, so the new program never has them; it
    stays uid 0, so it can still run the interpreter (which may live under /root).
    """
    if os.geteuid() != 0:
        return
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (1, 2, 3):
        if libc.prctl(24, cap, 0, 0, 0) != 0:  # PR_CAPBSET_DROP
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


def _run_unprivileged(code: str, *args: str) -> subprocess.CompletedProcess:
    """Run ``code`` where file modes are enforced (for root: without the capabilities that bypass them)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], capture_output=True, text=True,
                          timeout=60, preexec_fn=_drop_file_rights, env=env)


@pytest.fixture
def shared_tmp():
    """A folder every user can traverse (pytest's tmp_path is private to its owner)."""
    d = Path(tempfile.mkdtemp(prefix="evalkit-ro-"))
    d.chmod(0o755)
    yield d
    for p in sorted(d.rglob("*"), reverse=True):
        with __import__("contextlib").suppress(OSError):
            p.chmod(0o755 if p.is_dir() else 0o644)
    __import__("shutil").rmtree(d, ignore_errors=True)


def _can_drop_privileges() -> bool:
    d = Path(tempfile.mkdtemp(prefix="evalkit-ro-probe-"))
    try:
        d.chmod(0o555)
        p = _run_unprivileged("import sys; open(sys.argv[1] + '/x', 'w')", str(d))
        return p.returncode != 0 and "Permission denied" in p.stderr
    except (OSError, subprocess.SubprocessError):
        return False
    finally:
        d.chmod(0o755)
        __import__("shutil").rmtree(d, ignore_errors=True)


needs_unprivileged = pytest.mark.skipif(not _can_drop_privileges(), reason="cannot run a process that respects read-only file modes")


@needs_unprivileged
def test_check_writable_refuses_a_read_only_folder(shared_tmp):
    ro = shared_tmp / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    p = _run_unprivileged("""
        import sys
        from evalkit.paths import NotWritableError, check_writable
        assert check_writable(sys.argv[1], "EVALKIT_HOME", allow_read_only=True) is False
        try:
            check_writable(sys.argv[1], "results_dir")
        except NotWritableError as exc:
            print(exc)
    """, str(ro))
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == f"results_dir {ro} is not writable: Permission denied", p.stdout


@needs_unprivileged
def test_a_read_only_fully_populated_cache_is_still_read(shared_tmp):
    import numpy as np

    from evalkit.fileio import atomic_save_npy

    cache = shared_tmp / "home" / "embeddings" / "bb" / "suite" / "task"
    entry = cache / "abc.npy"
    atomic_save_npy(entry, np.arange(6, dtype=np.float32))
    locked = cache / "locked.npy"  # an entry whose lock file was left by the writer
    atomic_save_npy(locked, np.ones(3, dtype=np.float32))
    Path(f"{locked}.lock").touch()
    for p in sorted((shared_tmp / "home").rglob("*"), reverse=True):
        p.chmod(0o555 if p.is_dir() else 0o444)
    (shared_tmp / "home").chmod(0o555)
    p = _run_unprivileged("""
        import sys
        from pathlib import Path
        import numpy as np
        from evalkit.fileio import WriteError, file_lock
        entry, locked, missing = (Path(a) for a in sys.argv[1:])
        with file_lock(entry):  # before: PermissionError creating abc.npy.lock
            assert np.load(entry).tolist() == list(range(6))
        with file_lock(locked):
            assert np.load(locked).tolist() == [1, 1, 1]
        try:
            with file_lock(missing):
                raise SystemExit("a missing entry in a read-only cache must be refused")
        except WriteError as exc:
            print(exc)
    """, str(entry), str(locked), str(cache / "missing.npy"))
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith(f"cannot store {cache / 'missing.npy'}: its folder is not writable"), p.stdout
    assert not Path(f"{entry}.lock").exists()


# ---- 13. weights errors and file modes -------------------------------------------------------------


def test_empty_weights_file_gives_the_reason(tmp_path):
    from evalkit.backbones.checkpoint import read_checkpoint

    (tmp_path / "w.pth").write_bytes(b"")
    with pytest.raises(CheckpointError, match=r"w\.pth: the file is empty \(0 bytes"):
        read_checkpoint(tmp_path / "w.pth")


def test_text_file_as_weights_gives_a_one_line_reason(tmp_path):
    from evalkit.backbones.checkpoint import read_checkpoint

    for text in ("hello world\n", "just some notes\nline 2\n", "[1, 2, 3]"):
        (tmp_path / "w.pth").write_text(text)
        with pytest.raises(CheckpointError, match=r"not a PyTorch checkpoint \(torch.save\) or safetensors file") as e:
            read_checkpoint(tmp_path / "w.pth")
        assert "\n" not in str(e.value) and "pop from" not in str(e.value)


class _Boom:
    def __reduce__(self):
        return (os.system, ("true",))


@pytest.mark.parametrize("payload", [{"a": 1}, {"a": _Boom()}])
def test_a_raw_pickle_is_refused_cleanly_and_without_torch_warnings(payload, tmp_path):
    from evalkit.backbones.checkpoint import read_checkpoint

    with open(tmp_path / "w.pkl", "wb") as f:
        pickle.dump(payload, f, protocol=4)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(CheckpointError) as exc:
            read_checkpoint(tmp_path / "w.pkl")
    msg = str(exc.value)
    assert msg.startswith(f"refusing to load {tmp_path / 'w.pkl'}: it is a plain Python pickle") and "\n" not in msg
    assert "arbitrary unpickling" in msg and "nothing in it was run" in msg
    assert "Please file an issue" not in msg and "\x1b" not in msg
    assert [str(w.message) for w in caught] == []


def test_refused_torch_file_names_what_it_needs(tmp_path):
    import fractions

    import torch

    from evalkit.backbones.checkpoint import read_checkpoint

    torch.save({"a": fractions.Fraction(1, 2)}, tmp_path / "w.pth")
    with pytest.raises(CheckpointError, match=r"it needs the global fractions\.Fraction; allowed") as exc:
        read_checkpoint(tmp_path / "w.pth")
    assert "\n" not in str(exc.value) and "\x1b" not in str(exc.value)
    data = (tmp_path / "w.pth").read_bytes()
    (tmp_path / "t.pth").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"t\.pth: the zip archive is truncated or damaged") as exc:
        read_checkpoint(tmp_path / "t.pth")
    assert len(str(exc.value)) < 300


def test_legacy_torch_files_are_still_read(tmp_path):
    import torch

    from evalkit.backbones.checkpoint import read_checkpoint

    torch.save({"x": torch.ones(2)}, tmp_path / "w.pth", _use_new_zipfile_serialization=False)
    assert torch.equal(read_checkpoint(tmp_path / "w.pth")["x"], torch.ones(2))


def test_unreachable_user_url_does_not_name_a_release_page(home):
    from evalkit.backbones.sources import resolve_weights

    url = "https://127.0.0.1:9/mine/w.pth"
    with pytest.raises(CheckpointError) as exc:
        resolve_weights(url)
    assert "released at" not in str(exc.value) and "github.com" not in str(exc.value)


def test_user_url_error_through_the_zoo_does_not_name_maes_release_page(home):
    import evalkit

    with pytest.raises(CheckpointError) as exc:
        evalkit.create_backbone("mae", weights="https://127.0.0.1:9/mine/w.pth")
    assert "facebookresearch/mae" not in str(exc.value), str(exc.value)


@pytest.fixture
def umask():
    def set_(mask: int) -> None:
        os.umask(mask)

    old = os.umask(0o022)
    os.umask(old)
    yield set_
    os.umask(old)


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_atomic_writes_honour_the_umask(mask, mode, tmp_path, umask):
    import numpy as np

    from evalkit.fileio import atomic_save_npy, atomic_write_json

    umask(mask)
    for p in (atomic_write_json(tmp_path / "r.json", {"a": 1}), atomic_save_npy(tmp_path / "e.npy", np.zeros(2))):
        assert stat.S_IMODE(p.stat().st_mode) == mode, oct(p.stat().st_mode)


def test_downloads_honour_the_umask_and_leave_no_tmp(server, home, umask):
    from evalkit.backbones.sources import resolve_weights

    served, base = server
    (served / "w.pth").write_bytes(b"weights")
    umask(0o022)
    got = resolve_weights(f"{base}/w.pth")
    assert stat.S_IMODE(got.path.stat().st_mode) == 0o644
    side = got.path.with_name("w.pth.sha256")
    assert stat.S_IMODE(side.stat().st_mode) == 0o644
    assert sorted(p.name for p in got.path.parent.iterdir()) == ["w.pth", "w.pth.sha256"]


def test_host_tag_fits_the_tmp_name_pattern():
    from evalkit.fileio import host_tag, tmp_owner

    tag = host_tag()
    assert tmp_owner(f".evalkit-tmp-12@{tag}+abc_9+x.json.tmp") == (12, tag)
    assert socket.gethostname() and len(tag) <= 64
