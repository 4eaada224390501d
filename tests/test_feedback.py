"""Feedback of a real (shrunk) run: progress bars, TensorBoard scalars, W&B offline, rollout videos."""

from __future__ import annotations

import importlib.util

import pytest

from sweep_helpers import SHRUNK, load, records, run_evalkit, shared_home

pytestmark = pytest.mark.sim


def _has(mod: str) -> bool:
    return importlib.util.find_spec(mod) is not None


@pytest.mark.skipif(not (_has("tensorboard") and _has("wandb") and _has("imageio_ffmpeg")),
                    reason="pip install 'evalkit[logging,video]'")
def test_progress_scalars_and_videos(tmp_path, tmp_path_factory, gl_backend):
    home = shared_home(tmp_path_factory)
    res = tmp_path / "res"
    run = [*[a for a in SHRUNK if not a.startswith("protocol.train.length")], "protocol.train.length=2"]
    out = run_evalkit("run", *run, "progress=true", "video.enabled=true", "loggers.tensorboard=true",
                      "loggers.wandb=offline", f"results_dir={res}", home=home, cwd=tmp_path,
                      WANDB_SILENT="true")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "rollouts" in out.stderr and "train" in out.stderr  # tqdm bars go to stderr

    (path,) = records(res)
    rec = load(path)
    run_id = path.stem
    # videos: the best and the final evaluation, success in the name, one frame per step
    import imageio.v3 as iio

    videos = sorted((res / "videos" / run_id).glob("*.mp4"))
    assert {v.name.split("_")[0] for v in videos} == {"best", "final"}, videos
    assert all("_success" in v.name for v in videos)
    assert sorted(rec["videos"]) == sorted(str(v) for v in videos)
    frames = iio.imread(videos[-1], plugin="pyav") if _has("av") else iio.imread(videos[-1])
    assert frames.shape[0] == 20 and frames.shape[-1] == 3 and frames.std() > 0  # the shrunk run's max_steps

    # TensorBoard: the evaluation and loss scalars of this run
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (tb,) = (res / "tensorboard" / run_id).glob("events.out.tfevents.*")
    acc = EventAccumulator(str(tb))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"eval/success", "train/loss", "highest/success", "final/success"} <= tags, tags
    assert [e.step for e in acc.Scalars("eval/success")] == [1, 2]

    # W&B offline: a run file, no account
    assert list((res / "wandb").rglob("run-*.wandb"))
