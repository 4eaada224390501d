"""``evalkit pretrain ... launcher=slurm|submitit_local``: one job through submitit, a DDP rank per task."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

from evalkit.errors import EvalkitError
from evalkit.pretrain.train import load_checkpoint
from evalkit.pretrain.launch import PretrainJob, executor, launch_args, slurm_parameters, split_launcher

needs_submitit = pytest.mark.skipif(importlib.util.find_spec("submitit") is None,
                                    reason="pip install 'evalkit[launchers]' (submitit)")


def test_launcher_keys_are_split_off_and_default_to_runs_slurm_launcher():
    rest, launch = split_launcher(["method=tobo", "launcher=slurm", "launcher.nodes=2", "out=x"])
    assert rest == ["method=tobo", "out=x"] and launch == ["launcher=slurm", "launcher.nodes=2"]
    assert split_launcher(["method=tobo"]) == (["method=tobo"], None)
    opts = launch_args(["launcher=slurm", "launcher.nodes=2", "launcher.gpus=8", "launcher.partition=gpu"])
    assert (opts.nodes, opts.gpus, opts.partition) == (2, 8, "gpu")
    assert (opts.cpus, opts.time_min) == (8, 240)  # conf/launcher/slurm.yaml, as `run -m launcher=slurm`


@pytest.mark.parametrize("args,words", [
    (["launcher.nodes=2"], "needs a launcher"),
    (["launcher=ray"], "slurm"),
    (["launcher=slurm", "launcher.nodez=2"], "nodes"),
    (["launcher=slurm", "launcher.nodes=0"], "launcher.nodes must be an integer >= 1, got 0"),
    (["launcher=submitit_local", "launcher.nodes=2"], "1 node"),
])
def test_launcher_errors_are_one_line(args, words):
    with pytest.raises(EvalkitError) as err:
        launch_args(split_launcher(args)[1])
    assert words in str(err.value) and len(str(err.value).splitlines()) == 1


def test_slurm_job_has_a_rank_per_gpu_and_requeues_itself():
    opts = launch_args(["launcher=slurm", "launcher.nodes=2", "launcher.gpus=8", "launcher.partition=gpu",
                        "launcher.mem_gb=64"])
    params = slurm_parameters(opts)
    assert (params["nodes"], params["ntasks_per_node"], params["gpus_per_node"]) == (2, 8, 8)
    assert (params["partition"], params["mem"], params["time"]) == ("gpu", "64GB", 240)
    assert "account" not in params  # unset keys are left to the cluster's defaults
    job = PretrainJob(["method=tobo", "out=/x"])
    again = job.checkpoint()  # submitit's preemption/timeout hook: the same arguments, resumed from out=
    assert isinstance(again.function, PretrainJob) and again.function.args == job.args


@needs_submitit
@pytest.mark.skipif(bool(shutil.which("srun")), reason="this machine has Slurm")
def test_slurm_without_a_cluster_is_a_one_line_refusal(tmp_path):
    with pytest.raises(EvalkitError) as err:
        executor(launch_args(["launcher=slurm"]), tmp_path)
    assert "submitit_local" in str(err.value) and len(str(err.value).splitlines()) == 1


def _frames(root, clips: int = 2, frames: int = 12, size: int = 64) -> None:
    from PIL import Image

    rng = np.random.default_rng(0)
    for c in range(clips):
        (root / f"clip{c}").mkdir(parents=True)
        bg = rng.integers(0, 255, (size, size, 3), dtype=np.uint8)
        for t in range(frames):
            img = bg.copy()
            img[20:36, 2 * t:2 * t + 16] = 255
            Image.fromarray(img).save(root / f"clip{c}" / f"{t:03d}.png")


@needs_submitit
def test_submitit_local_job_pretrains_on_two_ranks_and_loads_in_the_zoo(tmp_path):
    """The Slurm path without a cluster: two local tasks join one gloo group through the exported
    torchrun variables, rank 0 writes the checkpoint, and the zoo loads it."""
    _frames(tmp_path / "frames")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "evalkit", "pretrain", "method=tobo", "pretrain=cpu_tiny",
           f"data={tmp_path / 'frames'}", f"out={out}", "pretrain.input_size=64", "pretrain.batch_size=4",
           "pretrain.epoch_length=8", "pretrain.steps=2", "pretrain.gap_min=1", "pretrain.gap_max=4",
           "launcher=submitit_local", "launcher.gpus=0", "launcher.tasks=2", "launcher.cpus=1"]
    env = {**os.environ, "EVALKIT_HOME": str(tmp_path / "home")}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "submitted submitit_local job" in done.stdout and "2 rank(s)" in done.stdout
    ckpt = load_checkpoint(out / "checkpoint-last.pth")
    assert ckpt["step"] == 2 and ckpt["args"].world_size == 2
    logs = sorted(p.name for p in (out / ".submitit").rglob("*_log.out"))
    assert len(logs) == 2 and any("_0_log" in n for n in logs) and any("_1_log" in n for n in logs)
    from evalkit.backbones import create_backbone

    backbone = create_backbone("tobo_vit_t16", weights=str(out / "checkpoint-last.pth"), input_size=64)
    assert torch.isfinite(backbone.embed(torch.zeros(1, 3, 73, 73, dtype=torch.uint8))).all()
