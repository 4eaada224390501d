"""Video label propagation end to end: the official layouts, the patch tokens, the command and the report.

- The DAVIS, VIP and JHMDB loaders read tiny folders written by ``scripts/make_tiny_davis.py`` in
  each official layout; a missing piece is a one-line error naming it.
- A ViT's patch tokens at another grid than its own (position embedding resampled), and at its own
  grid the tokens of its ordinary forward pass.
- ``python -m evalkit propagate backbone=random_vit_s16 backbone.weights=random dataset=davis
  data_root=<tiny folder>`` writes a record (reused the second time, features from the cache), a
  grid sweep writes one record per setting and names the best, and ``evalkit report`` prints the
  paper's label-propagation table with the published rows beside ours.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from evalkit.cli import main as cli_main
from evalkit.errors import EvalkitError, UnknownKeyError
from evalkit.propagate.datasets import DatasetLayoutError, FrameGeometry, make_dataset

ROOT = Path(__file__).resolve().parents[1]


def tiny_writer():
    spec = importlib.util.spec_from_file_location("make_tiny_davis", ROOT / "scripts" / "make_tiny_davis.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Tiny DAVIS, VIP and JHMDB folders (2 videos x 4 frames, 64x96)."""
    base = tmp_path_factory.mktemp("tiny")
    w = tiny_writer()
    for name in ("davis", "vip", "jhmdb"):
        assert w.main([str(base / name), "--dataset", name]) == 0
    return base


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path / "home"))
    return tmp_path / "home"


def test_davis_layout_is_read(tiny):
    ds = make_dataset("davis", tiny / "davis")
    videos = ds.videos()
    assert [v.name for v in videos] == ["tiny-0", "tiny-1"]
    assert len(videos[0].frames) == 4 and all(a is not None for a in videos[0].annotations)
    first = ds.first_labels(videos[0], (64, 96), (64, 96), (4, 6))
    assert first.shape == (3, 4, 6) and torch.allclose(first.sum(0), torch.ones(4, 6))  # background + 2 objects


def test_vip_layout_is_read(tiny):
    ds = make_dataset("vip", tiny / "vip")
    videos = ds.videos()
    assert [v.name for v in videos] == ["videos1", "videos2"]
    first = ds.first_labels(videos[0], (64, 96), (64, 96), (4, 6))
    assert first.shape == (20, 4, 6) and first[[0, 4, 13]].sum() > 0 and first[[1, 2, 3]].sum() == 0


def test_jhmdb_layout_is_read(tiny):
    ds = make_dataset("jhmdb", tiny / "jhmdb")
    videos = ds.videos()
    assert [v.name for v in videos] == ["wave/tiny_wave_0", "wave/tiny_wave_1"]
    assert videos[0].keypoints.shape == (2, 15, 4) and videos[0].keypoints.min() >= 0  # 1-based -> 0-based
    maps = ds.first_labels(videos[0], (64, 96), (64, 96), (4, 6))
    assert maps.shape == (16, 4, 6)


@pytest.mark.parametrize("name, remove, says", [
    ("davis", "ImageSets", "no file ImageSets/2017/val.txt"),
    ("davis", "Annotations/480p/tiny-1/00000.png", "no first-frame annotation Annotations/480p/tiny-1/00000.png"),
    ("davis", "JPEGImages/480p/tiny-0", "no .jpg frames in JPEGImages/480p/tiny-0"),
    ("vip", "lists", "no file lists/val_videos.txt"),
    ("vip", "Annotations/Category_ids", "no folder Annotations/Category_ids"),
    ("jhmdb", "joint_positions/wave/tiny_wave_1/joint_positions.mat",
     "no joint_positions/wave/tiny_wave_1/joint_positions.mat"),
    ("jhmdb", "splits", "no folder splits"),
])
def test_a_wrong_layout_is_one_line_naming_what_is_missing(tiny, tmp_path, name, remove, says):
    root = tmp_path / name
    shutil.copytree(tiny / name, root)
    target = root / remove
    shutil.rmtree(target) if target.is_dir() else target.unlink()
    with pytest.raises(DatasetLayoutError) as err:
        make_dataset(name, root).videos()
    msg = str(err.value)
    assert says in msg and "\n" not in msg and "docs/label-propagation.md" in msg
    with pytest.raises(DatasetLayoutError, match="the folder does not exist"):
        make_dataset(name, tmp_path / "nowhere")


def test_frame_geometry_rules():
    assert FrameGeometry("short", (480,), 64).input_size(480, 854) == (480, 832)  # DINO's read_frame
    assert FrameGeometry("long", (880,), 64).input_size(720, 1280) == (448, 880)  # CropMAE's one-size rule
    assert FrameGeometry("exact", (320, 320)).input_size(240, 320) == (320, 320)


def test_patch_tokens_at_another_grid():
    from evalkit.backbones import create_backbone

    b = create_backbone("tiny_test", weights="random")  # 32 px, patch 16: a 2x2 grid of its own
    x = torch.randint(0, 256, (2, 3, 40, 50), dtype=torch.uint8)
    t = b.patch_tokens(x, (48, 80))
    assert t.shape == (2, 3, 5, 32) and torch.isfinite(t).all()
    own = b.patch_tokens(x, (32, 32))
    pre = b.preprocessing
    z = torch.nn.functional.interpolate(x.float(), size=(32, 32), mode=pre.interpolation, antialias=True).clamp(0, 255)
    z = (z * pre.scale - torch.tensor(pre.mean).view(1, 3, 1, 1)) / torch.tensor(pre.std).view(1, 3, 1, 1)
    with torch.inference_mode():
        ref = b.net.forward_features(z)[:, 1:].reshape(2, 2, 2, -1)
    assert torch.allclose(own, ref, atol=1e-5)
    assert b.net.pos_embed.shape == (1, 5, 32) and tuple(b.net.patch_embed.grid_size) == (2, 2)  # left as it was
    with pytest.raises(EvalkitError, match="not a multiple of the patch size"):
        b.patch_tokens(x, (40, 40))


TINY_FRAMES = ["frame.size=[64]", "frame.multiple=16"]


def propagate_cli(*args: str) -> int:
    return cli_main(["propagate", *args])


def test_propagate_command_writes_a_record_and_the_report_prints_the_paper_table(tiny, tmp_path, home, capsys):
    res = tmp_path / "results"
    args = ["backbone=random_vit_s16", "backbone.weights=random", "dataset=davis", f"data_root={tiny / 'davis'}",
            f"results_dir={res}", *TINY_FRAMES]
    assert propagate_cli(*args) == 0
    out = capsys.readouterr().out
    assert "davis val random_vit_s16 m30-r30-k7-t0.1: J&F" in out and "new record" in out and "frames/s" in out
    (path,) = sorted((res / "propagation").glob("*.json"))
    rec = json.loads(path.read_text())
    assert rec["kind"] == "propagation" and rec["cell"] == {"dataset": "davis", "split": "val",
                                                            "backbone": "random_vit_s16", "settings": "m30-r30-k7-t0.1"}
    assert rec["settings"] == {"queue": 30, "radius": 30, "topk": 7, "temperature": 0.1} and rec["preset"] == "rsp"
    assert set(rec["metrics"]) == {"jf_mean", "j_mean", "f_mean"} and 0 <= rec["metrics"]["j_mean"] <= 100
    assert rec["backbone"]["weights_source"] == "random(seed=0)" and len(rec["backbone"]["weights_sha256"]) == 64
    assert rec["dataset"]["sizes"] == [{"frame": [64, 96], "input": [64, 96], "grid": [4, 6]}]
    assert rec["feature_cache"]["computed"] == 2 and rec["frames_per_s"]["features"] > 0
    for key in ("benchmark_id", "versions", "git_sha", "config", "created", "per_video", "seconds"):
        assert key in rec
    assert len(list((home / "propagation" / "features").rglob("*.npy"))) == 2  # one entry per video


    tiny_args = ["backbone=tiny_test", *args[1:]]  # a backbone that builds in milliseconds for the reruns
    assert propagate_cli(*tiny_args) == 0
    assert "new record" in capsys.readouterr().out
    assert propagate_cli(*tiny_args) == 0  # the same cell: the record is reused
    assert "reused record" in capsys.readouterr().out
    assert propagate_cli(*tiny_args, "force=true", "knn=dino") == 0  # another setting, features from the cache
    out = capsys.readouterr().out
    assert "m7-r12-k5-t0.1" in out and "all cached" in out and "2 from the cache" in out

    assert cli_main(["report", f"results_dir={res}", "out=none"]) == 0
    out = capsys.readouterr().out
    assert "tab:main_video_label_propagation" in out
    assert "| ToBo | 60.6 | 58.4 | 63.0 | 34.0 | 47.0 | 74.8 |" in out  # published, from tobo-paper.tex
    assert "| RSP | 60.1 | 57.4 | 62.8 | 33.8 | 44.6 | 73.4 |" in out
    assert len([ln for ln in out.splitlines() if ln.startswith("| random_vit_s16 (ours) | ")]) == 1
    ours = [ln for ln in out.splitlines() if ln.startswith("| tiny_test (ours)")]
    recs = [json.loads(p.read_text()) for p in (res / "propagation").glob("*.json")]
    best = max(r["metrics"]["jf_mean"] for r in recs if r["cell"]["backbone"] == "tiny_test")
    assert len(ours) == 1 and ours[0].split("|")[2].strip() == f"{best:.1f}"
    assert "tiny_test on davis: best of 2 setting(s)" in out


def test_grid_sweep_writes_one_record_per_setting_and_names_the_best(tiny, tmp_path, home, capsys):
    res = tmp_path / "results"
    assert propagate_cli("backbone=tiny_test", "backbone.weights=random", "dataset=jhmdb",
                         f"data_root={tiny / 'jhmdb'}", f"results_dir={res}", "sweep=grid", "grid.queue=[1,3]",
                         "grid.radius=[2]", "grid.topk=[1,5]", "grid.temperature=[0.7]", "frame.size=[64,96]",
                         "frame.rule=exact", "max_videos=1") == 0
    out = capsys.readouterr().out
    assert len(list((res / "propagation").glob("*.json"))) == 4
    assert "grid of 4 settings" in out and "best by PCK@0.1" in out


def test_propagate_arguments_are_checked_before_any_work(tiny, tmp_path, home, capsys):
    assert propagate_cli("backbone=random_vit_s16", "dataset=davis") == 2
    assert "propagate needs data_root=" in capsys.readouterr().err
    assert propagate_cli("backbone=random_vit_s16", "dataset=kitti", "data_root=x") == 2
    assert "unknown dataset 'kitti'; choose one of: davis, jhmdb, vip" in capsys.readouterr().err
    assert propagate_cli("backbone=random_vit_s16", "dataset=davis", "data_root=x", "topk=0") == 2
    assert "topk must be an integer >= 1" in capsys.readouterr().err
    assert propagate_cli("backbone=random_vit_s16", "dataset=davis", f"data_root={tmp_path}") == 2
    err = capsys.readouterr().err
    assert "DAVIS-2017 at" in err and "no file ImageSets/2017/val.txt" in err and err.count("\n") == 1
    from evalkit.propagate.cli import build_config

    with pytest.raises(UnknownKeyError, match="did you mean 'radius'"):
        build_config(["backbone=random_vit_s16", "dataset=davis", "data_root=x", "radus=3"])
    assert not (tmp_path / "results").exists()


def test_record_metrics_match_a_recomputation(tiny, tmp_path, home):
    """The record's J&F comes from the dataset's own scoring of the propagated labels (not a copy)."""
    from evalkit.propagate.run import PropagateConfig, run_propagation

    cfg = PropagateConfig(backbone="tiny_test", dataset="davis", data_root=str(tiny / "davis"), weights="random",
                          frame=FrameGeometry("short", (64,), 16), results_dir=tmp_path / "r", overrides={"topk": 1})
    (rec,) = run_propagation(cfg, echo=False)
    per = rec["per_video"]
    js = [v["j_mean"] for v in per]
    assert len(per) == 2 and rec["metrics"]["j_mean"] == pytest.approx(np.mean(js), abs=1e-3)


def test_propagate_help_imports_no_torch():
    import subprocess
    import sys

    code = ("import sys; from evalkit.cli import main; main(['propagate', '--help']); "
            "assert 'torch' not in sys.modules, 'torch imported'")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "usage: python -m evalkit propagate" in out.stdout and "knn=rsp|dino|cropmae" in out.stdout
