"""The ToBo paper's ablation axes as config values: what the decoder sees for each, the loss going
down for each on a tiny synthetic video, the multi-frame and same-frame data paths, the values in
the checkpoint's ``args``, and that the zoo loads the ablated checkpoints (registers included: it
embeds exactly as the pretrained encoder) and refuses a malformed one in one line."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from evalkit.errors import CheckpointError, UsageError
from evalkit.pretrain.data import ArraySource, FramePairs, PairSampler
from evalkit.pretrain.models import MaskedPretrainer, ModelConfig, mask_noise
from evalkit.pretrain.train import PretrainConfig, load_checkpoint, pretrain, save_checkpoint

TINY = dict(size="test", input_size=64, decoder_dim=32, decoder_depth=1, decoder_heads=2)
N = 16  # patches of the 64 px test encoder


@pytest.fixture(autouse=True)
def _one_thread():
    """One intra-op thread: on a shared 2-core machine two threads of these tiny models spin-wait 30x slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _video(n_frames: int = 14, size: int = 64, seed: int = 0) -> torch.Tensor:
    """A bright square moving right by 2 px a frame over a fixed random background: ``float [T, 3, S, S]``."""
    rng = np.random.default_rng(seed)
    out = np.repeat(rng.uniform(0, 0.3, (1, 3, size, size)).astype(np.float32), n_frames, 0)
    for t in range(n_frames):
        out[t, :, 20:36, 4 + 2 * t: 20 + 2 * t] = 1.0
    return torch.from_numpy(out)


def _decoder_inputs(model: MaskedPretrainer, reference: torch.Tensor, target: torch.Tensor) -> list[int]:
    """The token counts the decoder's first block sees in one forward pass (main path, then aux)."""
    seen: list[int] = []
    hook = model.decoder_blocks[0].register_forward_pre_hook(lambda _m, args: seen.append(args[0].shape[1]))
    try:
        out = model(reference, target, mask_noise(model.num_patches, 0, 0, torch.arange(target.shape[0])))
    finally:
        hook.remove()
    assert torch.isfinite(out["loss"])
    return seen


@pytest.mark.parametrize("b", [1, 2, 4, 8])
def test_with_b_bottleneck_tokens_the_decoder_sees_b_visible_and_mask_tokens(b):
    model = MaskedPretrainer(ModelConfig(method="tobo", num_bottleneck=b, **TINY))
    x = torch.rand(2, 3, 64, 64)
    visible = round(N * (1 - 0.9))
    assert model.encode(x).shape == (2, b + N, 64)
    assert _decoder_inputs(model, x, x) == [b + visible + (N - visible), b + N + N]  # ToBo, then the SiamMAE aux
    has_reg = "reg_token" in model.state_dict()
    assert has_reg == (b > 1) and (not has_reg or model.reg_token.shape == (1, b - 1, 64))


@pytest.mark.parametrize("encoding, bottleneck", [("joint", 1), ("separate", 4)])
def test_four_reference_frames_joint_keep_one_bottleneck_separate_give_one_per_frame(encoding, bottleneck):
    model = MaskedPretrainer(ModelConfig(method="tobo", reference_frames=4, reference_encoding=encoding, **TINY))
    video = _video()
    ref = torch.stack([video[0:4], video[1:5]])  # [2, F=4, 3, S, S]
    assert _decoder_inputs(model, ref, video[4:6]) == [bottleneck + N, bottleneck + 4 * N + N]
    siam = MaskedPretrainer(ModelConfig(method="siammae", reference_frames=4, reference_encoding=encoding, **TINY))
    assert _decoder_inputs(siam, ref, video[4:6]) == [bottleneck + 4 * N + N]
    with pytest.raises(ValueError, match="reference_frames=4"):
        model(video[:2], video[4:6], mask_noise(N, 0, 0, torch.arange(2)))  # one frame where four are due
    assert set(model.state_dict()) == set(MaskedPretrainer(ModelConfig(method="tobo", **TINY)).state_dict())


SETTINGS = {
    "2 bottleneck tokens": dict(num_bottleneck=2),
    "4 reference frames, joint": dict(reference_frames=4),
    "4 reference frames, separate": dict(reference_frames=4, reference_encoding="separate"),
    "no temporal difference": dict(same_frame=True),
    "no auxiliary loss": dict(aux_weight=0.0),
    "target masking 0.75": dict(mask_ratio=0.75),
}


@pytest.mark.parametrize("name", list(SETTINGS))
def test_the_loss_goes_down_for_each_ablation(name):
    changes = dict(SETTINGS[name])
    same_frame = changes.pop("same_frame", False)
    torch.manual_seed(0)
    model = MaskedPretrainer(ModelConfig(method="tobo", **TINY, **changes))
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, betas=(0.9, 0.95))
    video, f = _video(), model.cfg.reference_frames
    tgt = video[6:12]
    if same_frame:
        ref = tgt
    else:
        ref = torch.stack([video[t - f: t] for t in range(6, 12)]) if f > 1 else video[3:9]
    noise = mask_noise(model.num_patches, 0, 0, torch.arange(6))  # fixed masks: the same problem every step
    losses = []
    for _ in range(30):
        loss = model(ref, tgt, noise)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-5:]) < 0.85 * np.mean(losses[:5]), losses  # 0.75 to 0.79 here


def _numbered_clip(n: int = 200, size: int = 48) -> np.ndarray:
    """Frame ``t`` is grey level ``t`` everywhere: a frame's index reads back from its pixels."""
    return np.repeat(np.arange(n, dtype=np.uint8)[:, None, None, None], size, 1).repeat(size, 2).repeat(3, 3)


def _frame_index(x: torch.Tensor) -> np.ndarray:
    """The grey level of normalised frames ``[..., 3, S, S]`` (red channel, ImageNet mean/std)."""
    return np.rint((x[..., 0, :, :].mean((-1, -2)) * 0.229 + 0.485).numpy() * 255).astype(int)


def test_the_multi_frame_data_path_gives_evenly_spaced_references_before_the_target():
    pairs = FramePairs(ArraySource([_numbered_clip()], fps=30), input_size=32, repeats=3, gap_min=8, gap_max=40,
                       reference_frames=4)
    item = pairs[0]
    assert item["reference"].shape == (3, 4, 3, 32, 32) and item["target"].shape == (3, 3, 32, 32)
    for k in range(3):
        t = [*_frame_index(item["reference"][k]), int(_frame_index(item["target"][k]))]
        steps = np.diff(t)
        assert (steps == steps[0]).all() and steps[0] >= 2, t  # stride in [ceil(8/4), 40 // 4]
        assert 8 <= t[-1] - t[0] <= 40, t
    rng = np.random.default_rng(0)
    sampler = PairSampler(8, 40, reference_frames=4)
    spans = np.array([(lambda f: f[-1] - f[0])(sampler.sample_frames(200, 30, rng)) for _ in range(2000)])
    assert spans.min() == 8 and spans.max() == 40 and set(np.unique(spans % 4)) == {0}
    # a 15 fps clip: the gaps (given at 30 fps) halve, 4 to 20 frames, so the stride is 1 to 5
    half = np.array([np.diff(sampler.sample_frames(200, 15, rng)) for _ in range(500)])
    assert half.min() == 1 and half.max() == 5


def test_one_reference_frame_draws_exactly_the_pairs_of_before():
    for a, b in [(PairSampler(), PairSampler(reference_frames=1)), (PairSampler(1, 96), PairSampler(1, 96))]:
        r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
        for length, fps in [(300, 30), (50, 30), (7, 25)]:
            assert [list(a.sample(length, fps, r1)) for _ in range(50)] == [
                b.sample_frames(length, fps, r2) for _ in range(50)]


def test_no_temporal_difference_gives_the_target_as_its_own_reference():
    pairs = FramePairs(ArraySource([_numbered_clip()], fps=30), input_size=32, repeats=4, temporal_difference=False)
    item = pairs[0]
    assert torch.equal(item["reference"], item["target"]) and item["reference"].shape == (4, 3, 32, 32)
    with pytest.raises(ValueError, match="reference_frames=1"):
        PairSampler(temporal_difference=False, reference_frames=4)


def test_a_clip_too_short_for_the_references_is_skipped_and_counted():
    source = ArraySource([_numbered_clip(3), _numbered_clip(60)], fps=30)
    pairs = FramePairs(source, input_size=32, repeats=1, reference_frames=4)
    assert pairs[0]["reference"].shape == (1, 4, 3, 32, 32)  # clip 0 (3 frames) replaced by clip 1
    assert pairs.skipped_count == 1


class _Clips(torch.utils.data.Dataset):
    """Items of :func:`_video` with ``f`` references (``[2, f, 3, S, S]``, or ``[2, 3, S, S]`` for 1)."""

    def __init__(self, f: int, size: int = 64):
        self.video, self.f = _video(size=size), f

    def __len__(self) -> int:
        return 4

    def __getitem__(self, i: int) -> dict:
        ts = [6 + i, 7 + i]
        ref = torch.stack([self.video[t - self.f: t] for t in ts]) if self.f > 1 else self.video[[t - 3 for t in ts]]
        return {"reference": ref, "target": self.video[ts], "index": torch.tensor(i)}


@pytest.mark.parametrize("changes", [
    dict(num_bottleneck=4, reference_frames=2, reference_encoding="separate", gap_max=144, mask_ratio=0.95),
    dict(temporal_difference=False, aux_weight=0.0, gap_max=48),
])
def test_every_ablation_value_is_in_the_checkpoint_args(tmp_path, changes):
    cfg = PretrainConfig(method="tobo", batch_size=2, repeats=2, epochs=1, warmup_epochs=1, steps=1, log_every=100,
                         out=str(tmp_path), **TINY, **changes)
    ckpt = load_checkpoint(pretrain(cfg, _Clips(cfg.reference_frames)))
    assert isinstance(ckpt["args"], argparse.Namespace)
    for key, value in changes.items():
        assert getattr(ckpt["args"], key) == value, key
    assert ckpt["args"].target_mask_ratio == changes.get("mask_ratio", 0.9)  # None: the method's own
    defaults = dict(num_bottleneck=1, reference_frames=1, reference_encoding="joint", temporal_difference=True)
    for key, value in defaults.items():
        assert getattr(ckpt["args"], key) == changes.get(key, value), key


def _write_t16(path, **changes) -> None:
    model = MaskedPretrainer(ModelConfig(method="tobo", size="t16", input_size=128, decoder_dim=32, decoder_depth=1,
                                         decoder_heads=2, **changes))
    cfg = PretrainConfig(method="tobo", size="t16", input_size=128, **changes)
    save_checkpoint(path, {"model": model.state_dict(), "optimizer": {}, "epoch": 1, "scaler": {}, "step": 1,
                           "batch": 0, "args": argparse.Namespace(**vars(cfg))})


def _one_line_refusal(name: str, path) -> str:
    from evalkit.backbones import create_backbone

    with pytest.raises(CheckpointError) as err:
        create_backbone(name, weights=str(path), precision="fp32")
    assert len(str(err.value).splitlines()) == 1, str(err.value)
    return str(err.value)


def test_the_zoo_loads_multi_frame_and_register_checkpoints_and_refuses_malformed_ones_in_one_line(tmp_path):
    from evalkit.backbones import create_backbone

    _write_t16(tmp_path / "multi.pth", reference_frames=4, reference_encoding="separate")
    plain = create_backbone("tobo_vit_t16", weights=str(tmp_path / "multi.pth"), precision="fp32")
    _write_t16(tmp_path / "regs.pth", num_bottleneck=2)
    regs = create_backbone("tobo_vit_t16", weights=str(tmp_path / "regs.pth"), precision="fp32")
    assert (regs.net.num_prefix_tokens, regs.net.pos_embed.shape) == (2, (1, 2 + 64, 192))
    assert any("1 register token(s) (reg_token" in n for n in regs.weights.notes)
    assert regs.identity()["reg_tokens"] == 1 and "reg_tokens" not in plain.identity()  # plain keys unchanged
    good = load_checkpoint(tmp_path / "regs.pth")

    def variant(name: str, args: dict | None = None, drop: tuple[str, ...] = (), **model) -> str:
        ckpt = {**good, "model": {**{k: v for k, v in good["model"].items() if k not in drop}, **model}}
        if args is not None:
            ckpt["args"] = argparse.Namespace(**{**vars(good["args"]), **args})
        save_checkpoint(tmp_path / name, ckpt)
        return _one_line_refusal("tobo_vit_t16", tmp_path / name)

    assert "unexpected keys [extra_token]" in variant("extra.pth", extra_token=torch.zeros(1, 1, 192))
    assert "reg_token of shape (1, 1, 100) is not [1, R, 192]" in variant("wide.pth", reg_token=torch.zeros(1, 1, 100))
    assert "reg_token of shape (1, 192) is not" in variant("flat.pth", reg_token=torch.zeros(1, 192))
    assert "args say num_bottleneck=2 (1 register(s))" in variant("count.pth", reg_token=torch.zeros(1, 3, 192))
    no_regs = variant("none.pth", {"num_bottleneck": 4}, ("reg_token",))
    assert "num_bottleneck=4, but its encoder has no reg_token" in no_regs
    # registers are ToBo's alone: the other methods' zoo names still refuse the key
    assert "unexpected keys [reg_token]" in _one_line_refusal("siammae_vit_t16", tmp_path / "regs.pth")


T16 = dict(TINY, size="t16", input_size=128)  # the zoo's tobo_vit_t16 (ViT-Ti/16 at 128 px), a tiny decoder


def _encoder_at(sd: dict, cfg: PretrainConfig, size: int) -> MaskedPretrainer:
    """The pretrained encoder at ``size`` px: its patch positions resampled bicubic to the new grid
    (MAE's rule) here, independently of the zoo; CLS row as it was, registers without position."""
    model = MaskedPretrainer(ModelConfig(**{**vars(cfg.model_config()), "input_size": size})).eval()
    enc = {k: v for k, v in sd.items() if not (k == "mask_token" or k.startswith("decoder_"))}
    pos, old, new = enc["pos_embed"], cfg.input_size // 16, size // 16
    grid = pos[:, 1:].reshape(1, old, old, -1).permute(0, 3, 1, 2)
    grid = F.interpolate(grid, size=(new, new), mode="bicubic", align_corners=False)
    enc["pos_embed"] = torch.cat([pos[:, :1], grid.permute(0, 2, 3, 1).reshape(1, new * new, -1)], dim=1)
    missing, unexpected = model.load_state_dict(enc, strict=False)
    assert not unexpected and all(k == "mask_token" or k.startswith("decoder_") for k in missing)
    return model


def test_a_pretrained_four_bottleneck_checkpoint_embeds_in_the_zoo_exactly_as_its_encoder(tmp_path):
    from evalkit.backbones import create_backbone

    cfg = PretrainConfig(method="tobo", batch_size=2, repeats=2, epochs=1, warmup_epochs=1, steps=2, log_every=100,
                         out=str(tmp_path), num_bottleneck=4, **T16)
    last = pretrain(cfg, _Clips(1, size=128))
    sd = load_checkpoint(last)["model"]
    assert sd["reg_token"].shape == (1, 3, 192)
    encoder = _encoder_at(sd, cfg, 128)
    images = torch.randint(0, 256, (3, 3, 150, 170), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    zoo = create_backbone("tobo_vit_t16", weights=str(last), precision="fp32")
    assert zoo.identity()["reg_tokens"] == 3 and any("3 register token(s)" in n for n in zoo.weights.notes)
    with torch.no_grad():
        own = encoder.encode(zoo.preprocessing(images))  # [B, 4 + 64, D]: CLS, 3 registers, patches
        dense = encoder.encode(zoo.preprocessing.resized(images, (128, 128)))
    assert torch.allclose(zoo.embed(images), own[:, 0], rtol=0, atol=1e-6)
    tokens = zoo.patch_tokens(images, (128, 128))
    assert tokens.shape == (3, 8, 8, 192)  # the registers are not patches
    assert torch.allclose(tokens.reshape(3, 64, 192), dense[:, 4:], rtol=0, atol=1e-6)
    mean = create_backbone("tobo_vit_t16", weights=str(last), precision="fp32", pool="mean")
    assert torch.allclose(mean.embed(images), own[:, 4:].mean(1), rtol=0, atol=1e-6)
    # at 160 px the zoo resamples the patch positions and leaves the CLS and register rows alone
    big = create_backbone("tobo_vit_t16", weights=str(last), precision="fp32", input_size=160, resize=183)
    assert big.net.pos_embed.shape == (1, 4 + 100, 192) and "interpolated" in big.weights.notes[-1]
    encoder160 = _encoder_at(sd, cfg, 160)
    with torch.no_grad():
        own160 = encoder160.encode(big.preprocessing(images))
        dense160 = encoder160.encode(zoo.preprocessing.resized(images, (160, 160)))
    assert torch.allclose(big.embed(images), own160[:, 0], rtol=0, atol=1e-5)
    tokens160 = zoo.patch_tokens(images, (160, 160))  # label propagation's path: resampled for the pass
    assert tokens160.shape == (3, 10, 10, 192)
    assert torch.allclose(tokens160.reshape(3, 100, 192), dense160[:, 4:], rtol=0, atol=1e-5)
    # the registers matter: without them (or with a position on them) the CLS output differs
    with torch.no_grad():
        zoo.net.reg_token.zero_()
    assert not torch.allclose(zoo.embed(images), own[:, 0], rtol=0, atol=1e-4)


@pytest.mark.parametrize("keys, words", [
    (["method=mae", "pretrain.num_bottleneck=2"], "num_bottleneck=2 is a ToBo ablation"),
    (["method=mae", "pretrain.reference_frames=4"], "method=mae reads no reference frame"),
    (["method=tobo", "pretrain.temporal_difference=false", "pretrain.reference_frames=4"], "reference_frames=1"),
    (["method=tobo", "pretrain.reference_encoding=mean"], "unknown reference_encoding 'mean'"),
    (["method=tobo", "pretrain.num_bottleneck=0"], "must be at least 1"),
])
def test_an_ablation_that_does_not_apply_is_refused_in_one_line(keys, words, capsys, tmp_path):
    from evalkit import cli

    assert cli.main(["pretrain", *keys, "data=x", f"out={tmp_path / 'o'}"]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1, err


def test_the_command_line_reads_every_ablation_key():
    from evalkit.pretrain.cli import build_config

    cfg = build_config(["method=tobo", "data=x", "out=o", "pretrain.num_bottleneck=8", "pretrain.reference_frames=4",
                        "pretrain.reference_encoding=separate", "pretrain.gap_max=144", "pretrain.mask_ratio=0.95",
                        "pretrain.aux_weight=0"])
    assert (cfg.num_bottleneck, cfg.reference_frames, cfg.reference_encoding) == (8, 4, "separate")
    assert (cfg.gap_max, cfg.mask_ratio, cfg.aux_weight, cfg.temporal_difference) == (144, 0.95, 0.0, True)
    assert set(cfg.notes) >= {"bottleneck", "references"} and "7 register" in cfg.notes["bottleneck"]
    siam = build_config(["method=siammae", "data=x", "out=o", "pretrain.temporal_difference=false"])
    assert siam.temporal_difference is False
    with pytest.raises(UsageError):
        build_config(["method=mae", "data=x", "out=o", "pretrain.temporal_difference=false"])
