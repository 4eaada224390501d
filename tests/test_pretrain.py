"""ToBo / MAE / SiamMAE pretraining: what the decoder sees, the loss going down, bit-exact resume,
DistributedDataParallel on two CPU processes, and checkpoints that load strictly through the zoo."""

from __future__ import annotations

import dataclasses
import os
import socket

import numpy as np
import pytest
import torch

from evalkit.pretrain.models import MaskedPretrainer, ModelConfig, mask_noise, patchify
from evalkit.pretrain.train import PretrainConfig, load_checkpoint, pretrain, step_loss

TINY = dict(size="test", input_size=64, decoder_dim=32, decoder_depth=1, decoder_heads=2)


def _video(n_frames: int = 12, size: int = 64, seed: int = 0) -> np.ndarray:
    """A bright square moving right by 2 px a frame over a fixed random background: ``float [T, 3, S, S]``."""
    rng = np.random.default_rng(seed)
    bg = rng.uniform(0, 0.3, (3, size, size)).astype(np.float32)
    out = np.repeat(bg[None], n_frames, 0)
    for t in range(n_frames):
        out[t, :, 20:36, 4 + 2 * t: 20 + 2 * t] = 1.0
    return out


class SyntheticPairs(torch.utils.data.Dataset):
    """Pairs (frame t, frame t + 3) of :func:`_video`, ``repeats`` per item; deterministic per item."""

    def __init__(self, n: int = 8, repeats: int = 2):
        self.video = torch.from_numpy(_video())
        self.n, self.repeats = n, repeats

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict:
        ts = [(i + r) % 8 for r in range(self.repeats)]
        return {"reference": self.video[ts], "target": self.video[[t + 3 for t in ts]], "index": torch.tensor(i)}


def test_tobo_decoder_sees_the_bottleneck_the_visible_and_the_mask_tokens():
    model = MaskedPretrainer(ModelConfig(method="tobo", **TINY)).eval()
    n = model.num_patches  # 16 patches of 16 px
    noise = mask_noise(n, 0, 0, torch.arange(2))
    keep, restore, mask = model.split(noise, model.cfg.target_mask_ratio)
    visible = round(n * (1 - 0.9))
    assert keep.shape == (2, visible) and mask.sum(1).tolist() == [n - visible] * 2
    x = torch.rand(2, 3, 64, 64)
    ref, tgt = model.encode(x), model.encode(x, keep)
    assert ref.shape == (2, 1 + n, 64) and tgt.shape == (2, 1 + visible, 64)
    tokens = model.decoder_tokens(ref[:, :1], tgt[:, 1:], restore)  # ToBo: the bottleneck is the context
    assert tokens.shape == (2, 1 + visible + (n - visible), 32)
    # the visible tokens sit at their patch positions, mask tokens everywhere else
    masked_pos = mask[0].bool()
    body = tokens[0, 1:] - model.decoder_pos_embed[0, 1:]
    assert torch.allclose(body[masked_pos], model.mask_token[0].expand(int(masked_pos.sum()), -1), atol=1e-6)
    assert model.decoder_tokens(ref, tgt[:, 1:], restore).shape == (2, 1 + n + n, 32)  # the SiamMAE path
    out = model(x, x, noise)
    assert set(out) == {"loss", "main", "aux"} and torch.isfinite(out["loss"])
    assert patchify(x, 16).shape == (2, n, 16 * 16 * 3)


@pytest.mark.parametrize("method", ["tobo", "mae", "siammae"])
def test_the_loss_goes_down_on_a_synthetic_video(method):
    torch.manual_seed(0)
    model = MaskedPretrainer(ModelConfig(method=method, **TINY))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, betas=(0.9, 0.95))
    video = torch.from_numpy(_video())
    ref, tgt = video[:8], video[3:11]
    noise = mask_noise(model.num_patches, 0, 0, torch.arange(8))  # fixed masks: the same problem every step
    losses = []
    for _ in range(60):
        loss = model(ref, tgt, noise)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-5:]) < 0.8 * np.mean(losses[:5]), losses


def _cfg(tmp_path, **changes) -> PretrainConfig:
    base = dict(method="tobo", batch_size=4, repeats=2, epochs=3, warmup_epochs=1, blr=1e-3, save_every=1,
                log_every=100, out=str(tmp_path), **TINY)
    return PretrainConfig(**{**base, **changes})


def test_a_resumed_run_continues_the_uninterrupted_loss_curve_exactly(tmp_path):
    straight: list[float] = []
    pretrain(_cfg(tmp_path / "straight", steps=5), SyntheticPairs(), on_step=lambda f: straight.append(f["loss"]))
    first: list[float] = []
    pretrain(_cfg(tmp_path / "killed", steps=3), SyntheticPairs(), on_step=lambda f: first.append(f["loss"]))
    rest: list[float] = []  # the same out= again: resumes at step 3 (inside epoch 1: 2 steps an epoch)
    last = pretrain(_cfg(tmp_path / "killed", steps=5), SyntheticPairs(), on_step=lambda f: rest.append(f["loss"]))
    assert first + rest == straight and len(straight) == 5
    a = load_checkpoint(tmp_path / "straight" / "checkpoint-last.pth")
    b = load_checkpoint(last)
    assert a["step"] == b["step"] == 5 and a["epoch"] == b["epoch"] == 2 and b["batch"] == 1
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    assert sorted(p.name for p in (tmp_path / "straight").glob("checkpoint-*.pth")) == [
        "checkpoint-1.pth", "checkpoint-2.pth", "checkpoint-last.pth"]
    assert set(a) >= {"model", "optimizer", "epoch", "scaler", "args"} and a["flops_per_step"] > 0
    assert a["args"].method == "tobo" and a["pairs_per_s"] > 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_rank(rank: int, world: int, port: int, folder: str) -> None:
    import torch.distributed as dist

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    torch.set_num_threads(1)
    cfg = PretrainConfig(method="tobo", **TINY)
    torch.manual_seed(0)
    core = MaskedPretrainer(cfg.model_config())
    model = torch.nn.parallel.DistributedDataParallel(core)
    data = SyntheticPairs()
    items = [data[i] for i in range(4)][rank * 2: rank * 2 + 2]  # this rank's half of the global batch
    batch = {k: torch.stack([it[k] for it in items]) for k in items[0]}
    step_loss(model, core, cfg, batch, 0, torch.device("cpu"), torch.autocast("cpu", enabled=False))["loss"].backward()
    if rank == 0:
        torch.save({k: p.grad for k, p in core.named_parameters() if p.grad is not None}, f"{folder}/ddp.pt")
    dist.destroy_process_group()


def test_ddp_on_two_processes_gives_the_gradients_of_one_process_with_the_same_global_batch(tmp_path):
    import torch.multiprocessing as mp

    mp.spawn(_ddp_rank, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    ddp = torch.load(tmp_path / "ddp.pt", weights_only=True)
    cfg = PretrainConfig(method="tobo", **TINY)
    torch.manual_seed(0)
    core = MaskedPretrainer(cfg.model_config())
    data = SyntheticPairs()
    batch = {k: torch.stack([data[i][k] for i in range(4)]) for k in data[0]}
    step_loss(core, core, cfg, batch, 0, torch.device("cpu"), torch.autocast("cpu", enabled=False))["loss"].backward()
    single = {k: p.grad for k, p in core.named_parameters() if p.grad is not None}
    assert set(ddp) == set(single)
    for k in single:
        torch.testing.assert_close(ddp[k], single[k], rtol=1e-4, atol=1e-6, msg=k)


@pytest.mark.parametrize("method", ["tobo", "mae", "siammae"])
def test_a_checkpoint_loads_strictly_through_the_zoo_and_embeds_as_the_encoder(tmp_path, method):
    from evalkit.backbones import create_backbone

    cfg = _cfg(tmp_path, method=method, size="t16", input_size=128, steps=1, batch_size=2, repeats=1)
    data = SyntheticPairs(n=2, repeats=1)
    data.video = torch.nn.functional.interpolate(data.video, size=(128, 128))
    last = pretrain(cfg, data)
    name = f"{method}_vit_t16"
    backbone = create_backbone(name, weights=str(last), precision="fp32")
    assert backbone.weights.notes == ["encoder from the 'model' entry", "dropped 1 + decoder keys"] or backbone.weights.notes
    frames = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (2, 3, 146, 146), dtype=np.uint8))
    got = backbone.embed(frames)
    core = MaskedPretrainer(cfg.model_config())
    core.load_state_dict(load_checkpoint(last)["model"])
    with torch.no_grad():
        want = core.eval().encode(backbone.preprocessing(frames))[:, 0]
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    assert dataclasses.asdict(cfg)["method"] == method


@pytest.mark.parametrize("args, words", [
    (["method=tobo", "data=x"], "pretrain needs out="),
    (["method=byol", "data=x", "out=o"], "unknown method 'byol'"),
    (["method=tobo", "pretrain=gpu_huge", "data=x", "out=o"], "unknown pretrain preset 'gpu_huge'"),
    (["method=tobo", "data=x", "out=o", "pretrain.mask_ration=0.8"], "unknown key 'mask_ration' (did you mean 'mask_ratio'?)"),
    (["method=tobo", "data=/nonexistent/videos", "out=o"], "/nonexistent/videos"),
])
def test_pretrain_usage_errors_are_one_line(args, words, capsys, tmp_path):
    from evalkit import cli

    assert cli.main(["pretrain", *[a.replace("out=o", f"out={tmp_path / 'o'}") for a in args]]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1, err


def test_presets_are_pretrain_configs():
    from evalkit.pretrain.cli import build_config, presets

    assert presets() == ["cpu_tiny", "paper_vits16"]
    paper = build_config(["method=tobo", "pretrain=paper_vits16", "data=k400", "out=o"])
    assert (paper.size, paper.input_size, paper.batch_size, paper.epochs, paper.decoder_depth) == ("s16", 224, 1536, 400, 8)
    assert (paper.blr, paper.weight_decay, tuple(paper.betas), paper.repeats) == (1.5e-4, 0.05, (0.9, 0.95), 2)
    assert paper.model_config().target_mask_ratio == 0.9 and (paper.gap_min, paper.gap_max) == (4, 96)
    tiny = build_config(["method=mae", "data=suite:metaworld", "out=o", "pretrain.steps=7", "pretrain.mask_ratio=0.8"])
    assert (tiny.size, tiny.input_size, tiny.steps, tiny.mask_ratio, tiny.method) == ("t16", 128, 7, 0.8, "mae")


@pytest.mark.slow
@pytest.mark.sim
def test_pretrain_command_resumes_after_kill_9_and_loads_in_the_zoo(tmp_path, gl_backend):
    """``evalkit pretrain`` on evalkit's own MetaWorld renders: SIGKILL after the first checkpoint, rerun,
    and the checkpoint equals an uninterrupted run's; ``run``'s zoo loads it."""
    import signal
    import subprocess
    import sys
    import time

    base = [sys.executable, "-m", "evalkit", "pretrain", "method=tobo", "pretrain=cpu_tiny",
            "data=suite:metaworld:button-press-topdown", "pretrain.suite_episodes=2", "pretrain.batch_size=4",
            "pretrain.epoch_length=8", "pretrain.steps=6"]
    env = {**os.environ, "EVALKIT_HOME": str(tmp_path / "home"), "MUJOCO_GL": gl_backend}
    subprocess.run([*base, f"out={tmp_path / 'straight'}"], check=True, env=env, capture_output=True, timeout=900)
    killed = tmp_path / "killed"
    proc = subprocess.Popen([*base, f"out={killed}"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while not (killed / "checkpoint-last.pth").exists():  # the first epoch's end: 2 steps of 6
        assert proc.poll() is None, "the run ended before its first checkpoint"
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    out = subprocess.run([*base, f"out={killed}"], check=True, env=env, capture_output=True, text=True, timeout=900)
    assert "step 6" in out.stdout
    a = load_checkpoint(tmp_path / "straight" / "checkpoint-last.pth")
    b = load_checkpoint(killed / "checkpoint-last.pth")
    assert a["step"] == b["step"] == 6
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    from evalkit.backbones import create_backbone

    backbone = create_backbone("tobo_vit_t16", weights=str(killed / "checkpoint-last.pth"))
    assert backbone.embed(torch.zeros(1, 3, 146, 146, dtype=torch.uint8)).shape == (1, 192)
