"""Launchers: the local process pool (joblib) for real, Slurm's config, Slurm's path through
submitit's local executor, and Ray when its plugin is installed."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import time

import pytest

from evalkit.errors import EvalkitError
from evalkit.sweep import check_launcher
from sweep_helpers import SHRUNK, load, records, run_evalkit, shared_home, start_evalkit


def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_module

    from evalkit.arguments import register_configs

    register_configs()
    with initialize_config_module(config_module="evalkit.conf", version_base="1.3"):
        return compose(config_name="config", overrides=overrides, return_hydra_config=True)


def _has(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


needs_submitit = pytest.mark.skipif(not _has("hydra_plugins.hydra_submitit_launcher"),
                                    reason="pip install 'evalkit[launchers]' (hydra-submitit-launcher)")
needs_joblib = pytest.mark.skipif(not _has("hydra_plugins.hydra_joblib_launcher"),
                                  reason="pip install 'evalkit[launchers]' (hydra-joblib-launcher)")


def test_default_launcher_is_hydras_basic():
    cfg = _compose([])
    assert cfg.launcher.name == "basic"
    assert cfg.hydra.launcher._target_.endswith("BasicLauncher")


@needs_submitit
def test_slurm_parameters_reach_submitit():
    cfg = _compose(["launcher=slurm", "launcher.partition=gpu-long", "launcher.gpus=2", "launcher.cpus=6",
                    "launcher.time_min=90", "launcher.mem_gb=32"])
    hl = cfg.hydra.launcher
    assert hl._target_.endswith("submitit_launcher.SlurmLauncher")
    assert (hl.partition, hl.gpus_per_node, hl.cpus_per_task, hl.timeout_min, hl.mem_gb) == ("gpu-long", 2, 6, 90, 32)
    plain = _compose(["launcher=slurm"]).hydra.launcher  # nothing site-specific by default
    assert plain.partition is None and plain.account is None and plain.qos is None


@needs_joblib
def test_joblib_parameters():
    cfg = _compose(["launcher=joblib", "launcher.n_jobs=3"])
    assert cfg.hydra.launcher._target_.endswith("JoblibLauncher") and cfg.hydra.launcher.n_jobs == 3


def test_unknown_launcher_is_a_one_line_error(tmp_path):
    out = run_evalkit("run", "launcher=nope", f"results_dir={tmp_path}", home=tmp_path, cwd=tmp_path)
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert out.returncode != 0 and len(lines) == 1 and "unknown launcher 'nope'" in lines[0] and "slurm" in lines[0]


def test_missing_plugin_names_the_extra():
    if _has("hydra_plugins.hydra_ray_launcher"):
        check_launcher("ray")
        return
    with pytest.raises(EvalkitError, match=r"pip install 'evalkit\[ray\]'"):
        check_launcher("ray")


@pytest.mark.sim
@needs_joblib
def test_local_process_pool_runs_a_sweep_names_a_killed_worker_and_the_rerun_completes_its_cell(
        tmp_path, tmp_path_factory, gl_backend):
    """A two-cell sweep in joblib's process pool: the worker running seed 1 is killed inside its cell;
    the dead one is named, and the same command runs the sweep to completion in the pool."""
    home = shared_home(tmp_path_factory)
    res = tmp_path / "res"
    args = ["run", "-m", "launcher=joblib", "launcher.n_jobs=2", "launcher.torch_threads=1", *SHRUNK,
            "seed=0,1", f"results_dir={res}"]
    proc = start_evalkit(*args, home=home, cwd=tmp_path)
    running = res / "runs" / ".running"
    victim = None
    try:
        deadline = time.time() + 300
        while victim is None and time.time() < deadline and proc.poll() is None:
            for marker in running.glob("*seed1__*.json") if running.is_dir() else []:
                try:
                    victim = json.loads(marker.read_text())["pid"]
                except (OSError, ValueError):
                    continue  # being written
            time.sleep(0.02)
        assert victim is not None, "the seed-1 cell never started"
        os.kill(victim, signal.SIGKILL)  # the worker dies inside the cell, as under the OOM killer
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.killpg(signal.SIGKILL)
            proc.wait(timeout=60)
    assert proc.returncode != 0
    assert (f"evalkit: unfinished cell metaworld/button-press-topdown [top_cap2] tiny_test quick seed 1: "
            f"its worker (pid {victim}) died") in err, err[-3000:]
    assert "run the same command again to complete them" in err
    assert 1 not in [load(p)["cell"]["seed"] for p in records(res)]  # (loky stops the pool's other job too)

    again = run_evalkit(*args, home=home, cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "Joblib" in again.stdout + again.stderr
    recs = [load(p) for p in records(res)]
    assert sorted(r["cell"]["seed"] for r in recs) == [0, 1]
    assert {r["config"]["launcher"]["name"] for r in recs} == {"joblib"}
    # one benchmark: a cell's id holds its precision, so a probe reading otherwise in the rerun would
    # make a new cell and leave the killed one's marker (the flake this test had before the probe's fix)
    assert len({r["benchmark_id"] for r in recs}) == 1
    assert not list(res.rglob("*.tmp")) and not list(home.rglob("*.tmp"))
    assert not list(running.glob("*.json"))  # every cell finished: no marker left
    assert "unfinished cell" not in again.stderr


@pytest.mark.sim
@needs_submitit
def test_slurm_path_with_submitits_local_executor(tmp_path, tmp_path_factory, gl_backend):
    home = shared_home(tmp_path_factory)
    res = tmp_path / "res"
    out = run_evalkit("run", "-m", "launcher=submitit_local", *SHRUNK, "seed=3", f"results_dir={res}",
                      home=home, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    (rec,) = [load(p) for p in records(res)]
    assert rec["cell"]["seed"] == 3 and rec["config"]["launcher"]["name"] == "submitit_local"
    assert list((res / "multirun" / ".submitit").rglob("*_result.pkl"))  # went through submitit's job files


@pytest.mark.sim
@pytest.mark.skipif(not _has("hydra_plugins.hydra_ray_launcher"), reason="pip install 'evalkit[ray]'")
def test_ray_launcher(tmp_path, tmp_path_factory, gl_backend):
    home = shared_home(tmp_path_factory)
    res = tmp_path / "res"
    out = run_evalkit("run", "-m", "launcher=ray", *SHRUNK, "seed=0", f"results_dir={res}", home=home, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert len(records(res)) == 1
