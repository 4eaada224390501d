"""Every zoo backbone loads a checkpoint written in its method's official layout, exactly.

For each registered zoo backbone the test writes a file the way the method's own code
saves it (exact key names and prefixes, the decoder/head/text-tower keys that are not
part of the encoder, the extra top-level entries such as ``optimizer``, ``epoch``,
``args``; random values), loads it through the registry, checks that every encoder
tensor arrived unchanged, and that ``embed`` equals a reference forward of the same
architecture with the same tensors. CLIP and SigLIP are checked against forwards written
here from their official key layouts (not through timm). Networks of one architecture
share their random tensors (:func:`encoder`), so ViT-L is generated once.
"""

from __future__ import annotations

import argparse
import os
import zlib
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

import evalkit
from evalkit.backbones.base import IMAGENET_MEAN, IMAGENET_STD
from evalkit.backbones.registry import backbone_entry
from evalkit.backbones.zoo import build_for_weights
from evalkit.errors import CheckpointError, EvalkitError

# Ordered by architecture, so the tensors (and files) of one architecture are made once
# and dropped before the next.
ZOO = sorted((n for n in evalkit.list_backbones()
              if backbone_entry(n).spec is not None and backbone_entry(n).module.startswith("evalkit.")),
             key=lambda n: (backbone_entry(n).spec.arch, n))
_ENCODERS: dict[tuple[str, int], dict[str, torch.Tensor]] = {}
_FILES: dict[tuple, Path] = {}
_SHA256: dict[Path, str] = {}
# Same architecture, same MAE-format writer and filter code: the B/16 and L/16 rows of the
# MAE family check every tensor; the embedding against the reference forward is checked
# for ToBo (and for every other layout and every ViT-S) only, to keep the suite short.
FORWARD_SKIP = {n for n in ZOO if n.split("_vit_")[0] in ("mae", "siammae", "rsp", "cropmae", "vc1", "mvp")
                and backbone_entry(n).spec.arch in ("vit_base_patch16_224", "vit_large_patch16_224")}


def spec_of(name: str):
    return backbone_entry(name).spec


def layout_of(name: str) -> str:
    base = name.split("_vit_")[0]
    if base in ("tobo", "mae", "siammae", "rsp", "cropmae", "vc1", "mvp"):
        return "mae"
    return base


def encoder(name: str) -> dict[str, torch.Tensor]:
    """Random encoder tensors (timm names) for the backbone's architecture at its native size.

    The matrices and convolution kernels are views into one random vector, each at its own
    offset (a multiple of a prime, so no two tensors of one shape hold the same values and a key
    loaded into another key's place is seen); the 1-D and integer tensors have storages of their
    own. ``torch.save`` writes a shared storage once, so a ViT-L file is ~30 MB instead of 1.2 GB
    and the registry reads and hashes it in milliseconds: the keys, shapes, layouts and filters
    under test are those of the real checkpoints."""
    spec = spec_of(name)
    size = spec.native_size or spec.preprocessing.input_size
    key = (spec.arch, size)
    if key not in _ENCODERS:
        _ENCODERS.clear()  # one architecture in memory at a time
        g = torch.Generator().manual_seed(zlib.crc32(repr(key).encode()))
        with torch.device("meta"):
            net = spec.build(size)
        shapes = net.state_dict()
        stride = 7919
        offset = {k: stride * i for i, k in enumerate(k for k, v in shapes.items()
                                                      if v.dtype.is_floating_point and v.ndim >= 2)}
        pool = 0.02 * torch.randn(max(shapes[k].numel() for k in offset) + stride * len(offset), generator=g)
        enc = {}
        for k, v in shapes.items():
            if v.dtype == torch.int64:
                enc[k] = torch.randint(0, 1000, v.shape, generator=g)
            elif k in offset:
                enc[k] = pool[offset[k]:offset[k] + v.numel()].view(v.shape)
            elif k.endswith("running_var"):
                enc[k] = torch.rand(v.shape, generator=g) + 0.5
            elif v.ndim == 1 and (k.endswith("weight") or "norm" in k):
                enc[k] = 1.0 + 0.1 * torch.randn(v.shape, generator=g)
            else:
                enc[k] = 0.02 * torch.randn(v.shape, generator=g)
        _ENCODERS[key] = enc
    return _ENCODERS[key]


def reference_net(name: str, enc: dict[str, torch.Tensor], input_size: int | None = None) -> torch.nn.Module:
    spec = spec_of(name)
    with torch.device("meta"):
        net = spec.build(input_size or spec.native_size or spec.preprocessing.input_size)
    net.load_state_dict(enc, strict=True, assign=True)
    return net.eval()


def rnd(*shape: int) -> torch.Tensor:
    return torch.randn(*shape)


# ---- writers: one per official layout ------------------------------------------------------


def write_mae(name: str, enc: dict, path: Path) -> None:
    d = enc["cls_token"].shape[-1]
    model = dict(enc)
    model.update({"mask_token": rnd(1, 1, 16), "decoder_embed.weight": rnd(16, d), "decoder_embed.bias": rnd(16),
                  "decoder_pos_embed": rnd(1, 197, 16), "decoder_blocks.0.norm1.weight": rnd(16),
                  "decoder_blocks.0.attn.qkv.weight": rnd(48, 16), "decoder_norm.weight": rnd(16),
                  "decoder_pred.weight": rnd(768, 16), "decoder_pred.bias": rnd(768)})
    if name.startswith("rsp"):
        model.update({"to_prior.0.weight": rnd(32, d), "to_prior.0.bias": rnd(32),
                      "to_posterior.0.weight": rnd(32, 2 * d), "to_posterior.2.bias": rnd(32)})
    ckpt = {"model": model, "optimizer": {"state": {}, "param_groups": [{"lr": 1.5e-4, "params": [0, 1]}]},
            "epoch": 399, "scaler": {"scale": 65536.0, "growth_factor": 2.0, "_growth_tracker": 10},
            "args": argparse.Namespace(model="mae_vit_small_patch16", mask_ratio=0.9, batch_size=64, epochs=400)}
    torch.save(ckpt, path)


def write_dino(name: str, enc: dict, path: Path) -> None:
    torch.save(dict(enc), path)  # the release: a bare teacher-backbone state dict


def dino_training_ckpt(enc: dict, student: dict) -> dict:
    head = {"head.mlp.0.weight": rnd(64, enc["cls_token"].shape[-1]), "head.mlp.0.bias": rnd(64),
            "head.mlp.2.weight": rnd(64, 64), "head.last_layer.weight_g": rnd(256, 1),
            "head.last_layer.weight_v": rnd(256, 64)}
    return {"student": {**{f"module.backbone.{k}": v for k, v in student.items()},
                        **{f"module.{k}": v for k, v in head.items()}},
            "teacher": {**{f"backbone.{k}": v for k, v in enc.items()}, **head},
            "optimizer": {"state": {}, "param_groups": []}, "epoch": 100,
            "args": argparse.Namespace(arch="vit_small", patch_size=16, out_dim=65536),
            "dino_loss": {"center": rnd(1, 256)}, "fp16_scaler": {"scale": 1024.0}}


def write_mocov3(name: str, enc: dict, path: Path) -> None:
    d = enc["cls_token"].shape[-1]
    head = {"head.0.weight": rnd(64, d), "head.1.weight": rnd(64), "head.1.bias": rnd(64),
            "head.1.running_mean": rnd(64), "head.1.running_var": rnd(64).abs(),
            "head.1.num_batches_tracked": torch.tensor(7), "head.3.weight": rnd(32, 64)}
    sd = {**{f"module.base_encoder.{k}": v for k, v in {**enc, **head}.items()},
          **{f"module.momentum_encoder.{k}": v + 1 for k, v in {**enc, **head}.items()},
          "module.predictor.0.weight": rnd(64, 32), "module.predictor.1.running_mean": rnd(64),
          "module.predictor.3.weight": rnd(32, 64)}
    torch.save({"epoch": 300, "arch": "vit_small", "state_dict": sd,
                "optimizer": {"state": {}, "param_groups": []}, "scaler": {"scale": 1.0}}, path)


def write_simclr(name: str, enc: dict, path: Path) -> None:
    d = enc["cls_token"].shape[-1]
    sd = {**{f"backbone.{k}": v for k, v in enc.items()}, "projector.0.weight": rnd(64, d),
          "projector.0.bias": rnd(64), "projector.1.running_mean": rnd(64), "projector.3.weight": rnd(32, 64),
          "classifier.weight": rnd(400, d), "classifier.bias": rnd(400)}
    torch.save({"epoch": 99, "global_step": 12345, "pytorch-lightning_version": "2.1.0", "state_dict": sd,
                "hyper_parameters": {"method": "simclr", "temperature": 0.2}}, path)


def write_r3m(name: str, enc: dict, path: Path) -> None:
    sd = {f"module.convnet.{k}": v for k, v in enc.items()}
    sd.update({"module.lang_enc.model.embeddings.word_embeddings.weight": rnd(50, 16),
               "module.lang_enc.model.transformer.layer.0.attention.q_lin.weight": rnd(16, 16),
               "module.lang_rew.pred.0.weight": rnd(32, 2048 * 2 + 16), "module.lang_rew.pred.0.bias": rnd(32),
               "module.lang_rew.pred.2.weight": rnd(1, 32)})
    torch.save({"r3m": sd, "optimizer": {"state": {}, "param_groups": []}, "global_step": 1000000}, path)


def write_dinov2(name: str, enc: dict, path: Path) -> None:
    torch.save({**enc, "mask_token": rnd(1, enc["cls_token"].shape[-1])}, path)


def clip_official(enc: dict) -> dict:
    """timm names -> OpenAI CLIP names (the inverse mapping, stated independently here)."""
    out = {"visual.conv1.weight": enc["patch_embed.proj.weight"], "visual.class_embedding": enc["cls_token"].reshape(-1),
           "visual.positional_embedding": enc["pos_embed"][0], "visual.proj": enc["head.weight"].t().contiguous()}
    for a, b in (("norm_pre", "ln_pre"), ("norm", "ln_post")):
        for wb in ("weight", "bias"):
            out[f"visual.{b}.{wb}"] = enc[f"{a}.{wb}"]
    for i in range(12):
        t, s = f"visual.transformer.resblocks.{i}.", f"blocks.{i}."
        for a, b in (("ln_1", "norm1"), ("ln_2", "norm2"), ("mlp.c_fc", "mlp.fc1"), ("mlp.c_proj", "mlp.fc2"),
                     ("attn.out_proj", "attn.proj")):
            for wb in ("weight", "bias"):
                out[f"{t}{a}.{wb}"] = enc[f"{s}{b}.{wb}"]
        out[f"{t}attn.in_proj_weight"] = enc[f"{s}attn.qkv.weight"]
        out[f"{t}attn.in_proj_bias"] = enc[f"{s}attn.qkv.bias"]
    return out


def write_clip(name: str, enc: dict, path: Path) -> Path:
    from safetensors.torch import save_file

    sd = clip_official(enc)
    sd.update({"token_embedding.weight": rnd(100, 64), "positional_embedding": rnd(77, 64),
               "transformer.resblocks.0.attn.in_proj_weight": rnd(192, 64), "ln_final.weight": rnd(64),
               "text_projection": rnd(64, 512), "logit_scale": torch.tensor(4.6052)})
    path = path.with_name("open_clip_model.safetensors")
    save_file({k: v.clone() for k, v in sd.items()}, str(path))  # a storage each, as safetensors requires
    return path


def siglip_official(enc: dict) -> dict:
    """timm names -> Hugging Face SigLIP names (q/k/v split, attention-pool head)."""
    v = "vision_model."
    d = enc["pos_embed"].shape[-1]
    out = {f"{v}embeddings.patch_embedding.weight": enc["patch_embed.proj.weight"],
           f"{v}embeddings.patch_embedding.bias": enc["patch_embed.proj.bias"],
           f"{v}embeddings.position_embedding.weight": enc["pos_embed"][0],
           f"{v}post_layernorm.weight": enc["norm.weight"], f"{v}post_layernorm.bias": enc["norm.bias"],
           f"{v}head.probe": enc["attn_pool.latent"],
           f"{v}head.attention.in_proj_weight": torch.cat([enc["attn_pool.q.weight"], enc["attn_pool.kv.weight"]]),
           f"{v}head.attention.in_proj_bias": torch.cat([enc["attn_pool.q.bias"], enc["attn_pool.kv.bias"]])}
    for a, b in (("attention.out_proj", "attn_pool.proj"), ("layernorm", "attn_pool.norm"),
                 ("mlp.fc1", "attn_pool.mlp.fc1"), ("mlp.fc2", "attn_pool.mlp.fc2")):
        for wb in ("weight", "bias"):
            out[f"{v}head.{a}.{wb}"] = enc[f"{b}.{wb}"]
    for i in range(12):
        t, s = f"{v}encoder.layers.{i}.", f"blocks.{i}."
        for a, b in (("layer_norm1", "norm1"), ("layer_norm2", "norm2"), ("mlp.fc1", "mlp.fc1"),
                     ("mlp.fc2", "mlp.fc2"), ("self_attn.out_proj", "attn.proj")):
            for wb in ("weight", "bias"):
                out[f"{t}{a}.{wb}"] = enc[f"{s}{b}.{wb}"]
        for wb in ("weight", "bias"):
            q, k, vv = enc[f"{s}attn.qkv.{wb}"].split(d, dim=0)
            out[f"{t}self_attn.q_proj.{wb}"], out[f"{t}self_attn.k_proj.{wb}"], out[f"{t}self_attn.v_proj.{wb}"] = q, k, vv
    return out


def write_siglip(name: str, enc: dict, path: Path) -> Path:
    from safetensors.torch import save_file

    sd = siglip_official(enc)
    sd.update({"text_model.embeddings.token_embedding.weight": rnd(100, 64),
               "text_model.encoder.layers.0.self_attn.q_proj.weight": rnd(64, 64),
               "text_model.final_layer_norm.weight": rnd(64), "text_model.head.weight": rnd(768, 64),
               "logit_scale": rnd(1), "logit_bias": rnd(1)})
    path = path.with_name("model.safetensors")
    save_file({k: v.clone() for k, v in sd.items()}, str(path))  # a storage each, as safetensors requires
    return path


WRITERS = {"mae": write_mae, "dino": write_dino, "mocov3": write_mocov3, "simclr": write_simclr,
           "r3m": write_r3m, "dinov2": write_dinov2, "clip": write_clip, "siglip": write_siglip}


def write(name: str, tmp_path: Path) -> tuple[Path, dict]:
    """Write ``name``'s checkpoint into ``tmp_path``; returns the file and the encoder tensors."""
    enc = encoder(name)
    path = WRITERS[layout_of(name)](name, enc, tmp_path / f"{name}.pth") or tmp_path / f"{name}.pth"
    return path, enc


def written(name: str, tmp_dir: Path) -> tuple[Path, dict]:
    """Like :func:`write`, but one file per (layout, architecture) is shared by read-only tests."""
    spec = spec_of(name)
    key = (layout_of(name), spec.arch, name.startswith("rsp"))
    if key not in _FILES:
        for old in [k for k in _FILES if k[1] != spec.arch]:
            _SHA256.pop(_FILES[old], None)
            _FILES.pop(old).unlink(missing_ok=True)
        d = tmp_dir / "_".join(map(str, key)).replace(" ", "").replace("(", "").replace(")", "").replace(",", "")
        d.mkdir(parents=True, exist_ok=True)
        _FILES[key], _ = write(name, d)
    return _FILES[key], encoder(name)


def file_sha256(path: Path) -> str:
    """The file's sha256, computed here (with hashlib) once per shared file."""
    if path not in _SHA256:
        import hashlib

        with open(path, "rb") as f:
            _SHA256[path] = hashlib.file_digest(f, "sha256").hexdigest()
    return _SHA256[path]


@pytest.fixture(scope="module")
def shared_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("zoo_files")


# ---- reference forwards from the official layouts ------------------------------------------


def _ln(x, sd, p, eps):
    return F.layer_norm(x, x.shape[-1:], sd[p + ".weight"], sd[p + ".bias"], eps)


def _mha(q_in, kv_in, w, b, ow, ob, heads):
    """Multi-head attention from a fused in-projection, as nn.MultiheadAttention computes it."""
    out, _ = F.multi_head_attention_forward(
        q_in.transpose(0, 1), kv_in.transpose(0, 1), kv_in.transpose(0, 1), q_in.shape[-1], heads, w, b,
        None, None, False, 0.0, ow, ob, training=False, need_weights=False)
    return out.transpose(0, 1)


def clip_reference(sd: dict, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """OpenAI CLIP's VisionTransformer forward from ``visual.*`` tensors: (ln_post CLS, projected)."""
    v = "visual."
    t = F.conv2d(x, sd[v + "conv1.weight"], stride=16).flatten(2).transpose(1, 2)
    cls = sd[v + "class_embedding"].expand(t.shape[0], 1, -1)
    t = torch.cat([cls, t], 1) + sd[v + "positional_embedding"]
    t = _ln(t, sd, v + "ln_pre", 1e-5)
    for i in range(12):
        p = f"{v}transformer.resblocks.{i}."
        h = _ln(t, sd, p + "ln_1", 1e-5)
        t = t + _mha(h, h, sd[p + "attn.in_proj_weight"], sd[p + "attn.in_proj_bias"],
                     sd[p + "attn.out_proj.weight"], sd[p + "attn.out_proj.bias"], 12)
        h = F.linear(_ln(t, sd, p + "ln_2", 1e-5), sd[p + "mlp.c_fc.weight"], sd[p + "mlp.c_fc.bias"])
        h = h * torch.sigmoid(1.702 * h)  # QuickGELU
        t = t + F.linear(h, sd[p + "mlp.c_proj.weight"], sd[p + "mlp.c_proj.bias"])
    c = _ln(t[:, 0], sd, v + "ln_post", 1e-5)
    return c, c @ sd[v + "proj"]


def siglip_reference(sd: dict, x: torch.Tensor) -> torch.Tensor:
    """Hugging Face SiglipVisionTransformer forward (pooler output) from ``vision_model.*`` tensors."""
    v = "vision_model."
    t = F.conv2d(x, sd[v + "embeddings.patch_embedding.weight"], sd[v + "embeddings.patch_embedding.bias"], stride=16)
    t = t.flatten(2).transpose(1, 2) + sd[v + "embeddings.position_embedding.weight"]
    heads, d = 12, t.shape[-1]
    for i in range(12):
        p = f"{v}encoder.layers.{i}."
        h = _ln(t, sd, p + "layer_norm1", 1e-6)
        q, k, vv = (F.linear(h, sd[f"{p}self_attn.{n}_proj.weight"], sd[f"{p}self_attn.{n}_proj.bias"])
                    .reshape(h.shape[0], -1, heads, d // heads).transpose(1, 2) for n in "qkv")
        a = torch.softmax(q @ k.transpose(-1, -2) / (d // heads) ** 0.5, -1) @ vv
        a = a.transpose(1, 2).reshape(h.shape)
        t = t + F.linear(a, sd[p + "self_attn.out_proj.weight"], sd[p + "self_attn.out_proj.bias"])
        h = F.linear(_ln(t, sd, p + "layer_norm2", 1e-6), sd[p + "mlp.fc1.weight"], sd[p + "mlp.fc1.bias"])
        t = t + F.linear(F.gelu(h, approximate="tanh"), sd[p + "mlp.fc2.weight"], sd[p + "mlp.fc2.bias"])
    t = _ln(t, sd, v + "post_layernorm", 1e-6)
    probe = sd[v + "head.probe"].expand(t.shape[0], -1, -1)
    h = _mha(probe, t, sd[v + "head.attention.in_proj_weight"], sd[v + "head.attention.in_proj_bias"],
             sd[v + "head.attention.out_proj.weight"], sd[v + "head.attention.out_proj.bias"], heads)
    m = F.linear(_ln(h, sd, v + "head.layernorm", 1e-6), sd[v + "head.mlp.fc1.weight"], sd[v + "head.mlp.fc1.bias"])
    h = h + F.linear(F.gelu(m, approximate="tanh"), sd[v + "head.mlp.fc2.weight"], sd[v + "head.mlp.fc2.bias"])
    return h[:, 0]


def dinov2_pos(pos: torch.Tensor, new: int) -> torch.Tensor:
    """DINOv2's interpolate_pos_encoding, stated here: bicubic, scale (new + 0.1) / old, no antialias."""
    grid = pos[:, 1:]
    old = int(grid.shape[1] ** 0.5)
    g = grid.reshape(1, old, old, -1).permute(0, 3, 1, 2)
    g = F.interpolate(g, scale_factor=((new + 0.1) / old,) * 2, mode="bicubic", antialias=False)
    return torch.cat([pos[:, :1], g.permute(0, 2, 3, 1).reshape(1, new * new, -1)], 1)


def expected_embedding(name: str, b, enc: dict, path: Path, x: torch.Tensor) -> torch.Tensor:
    layout = layout_of(name)
    with torch.no_grad():
        if layout == "clip":
            from safetensors.torch import load_file

            return clip_reference(load_file(str(path)), x)[0]
        if layout == "siglip":
            from safetensors.torch import load_file

            return siglip_reference(load_file(str(path)), x)
        if layout == "r3m":
            net = reference_net(name, enc)
            mean, std = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
            return net((x / 255.0 - mean) / std)  # R3M's forward: obs / 255, normlayer, convnet
        if layout == "dinov2":
            enc = {**enc, "pos_embed": dinov2_pos(enc["pos_embed"], 16)}
            return reference_net(name, enc, input_size=224).forward_features(x)[:, 0]
        return reference_net(name, enc).forward_features(x)[:, 0]


def frames(n: int = 1) -> torch.Tensor:
    return torch.randint(0, 256, (n, 3, 256, 256), dtype=torch.uint8, generator=torch.Generator().manual_seed(5))


# ---- the tests -------------------------------------------------------------------------------


def test_zoo_covers_the_papers_tables():
    for name in ("tobo", "tobo_vit_b16", "tobo_vit_l16", "mae", "siammae", "rsp", "cropmae", "dino", "mocov3",
                 "simclr", "r3m", "vc1", "vc1_vit_l16", "mvp", "mvp_vit_b16", "dinov2", "clip", "siglip"):
        assert name in ZOO
    assert {"random_vit_s16", "random_vit_b16", "random_vit_l16"} <= set(evalkit.list_backbones())


@pytest.mark.parametrize("name", ZOO)
def test_official_layout_loads_exactly(name, shared_dir):
    path, enc = written(name, shared_dir)
    b = evalkit.create_backbone(name, weights=str(path))
    got = b.net.state_dict()
    assert set(got) == set(enc), (set(got) ^ set(enc))
    for k, v in enc.items():
        if layout_of(name) == "dinov2" and k == "pos_embed":
            assert torch.allclose(got[k], dinov2_pos(v, 16), atol=1e-6)
            continue
        assert torch.equal(got[k], v), k
    assert b.weights.sha256 == file_sha256(path) and b.weights.source == str(path)
    x = frames()
    out = b.embed(x)
    assert out.shape == (1, b.embed_dim) and torch.isfinite(out).all()
    if name not in FORWARD_SKIP:
        expect = expected_embedding(name, b, enc, path, b.preprocessing(x))
        assert torch.allclose(out, expect, atol=2e-4, rtol=1e-4), (out - expect).abs().max()
    if layout_of(name) == "dinov2":
        assert any("interpolated" in n for n in b.weights.notes)
    else:
        assert not any("interpolated" in n for n in b.weights.notes)


@pytest.mark.parametrize("name", ZOO)
def test_refuses_without_weights(name, monkeypatch, tmp_path):
    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path))  # no published file on disk
    with pytest.raises(EvalkitError) as exc:
        evalkit.create_backbone(name)
    msg = str(exc.value)
    assert "needs weights" in msg and "backbone.weights=" in msg and "weights=random" in msg


def test_random_weights_are_explicit_and_recorded():
    b = evalkit.create_backbone("tobo", weights="random")
    assert b.weights.source == "random(seed=0)" and "not a trained ToBo" in b.weights.notes[0]
    assert b.embed_dim == 384 and b.preprocessing.input_size == 224


def test_clip_proj_pool_is_clips_image_embedding(shared_dir):
    path, enc = written("clip", shared_dir)
    b = evalkit.create_backbone("clip", weights=str(path), pool="proj")
    assert b.embed_dim == 512
    x = frames()
    from safetensors.torch import load_file

    with torch.no_grad():
        _, proj = clip_reference(load_file(str(path)), b.preprocessing(x))
    assert torch.allclose(b.embed(x), proj, atol=2e-4, rtol=1e-4)


def test_dino_training_checkpoint_teacher_by_default_student_selectable(tmp_path):
    enc = encoder("dino")
    student = {k: v + 0.5 for k, v in enc.items()}
    torch.save(dino_training_ckpt(enc, student), tmp_path / "checkpoint.pth")
    teacher = evalkit.create_backbone("dino", weights=str(tmp_path / "checkpoint.pth"))
    for k, v in enc.items():
        assert torch.equal(teacher.net.state_dict()[k], v), k
    stud = evalkit.create_backbone("dino", weights=str(tmp_path / "checkpoint.pth"), which="student")
    for k, v in student.items():
        assert torch.equal(stud.net.state_dict()[k], v), k
    assert teacher.identity() != stud.identity()  # the embedding cache tells them apart
    with pytest.raises(EvalkitError, match="which"):
        evalkit.create_backbone("dino", weights=str(tmp_path / "checkpoint.pth"), which="both")
    write_dino("dino", enc, tmp_path / "release.pth")
    with pytest.raises(CheckpointError, match="training checkpoint"):
        evalkit.create_backbone("dino", weights=str(tmp_path / "release.pth"), which="student")


def test_pos_embed_interpolated_only_when_resolution_differs(shared_dir):
    path, enc = written("tobo", shared_dir)
    same = evalkit.create_backbone("tobo", weights=str(path))
    assert not any("interpolated" in n for n in same.weights.notes)
    small = evalkit.create_backbone("tobo", weights=str(path), input_size=160, resize=182)
    assert small.net.pos_embed.shape == (1, 1 + 10 * 10, 384)
    assert any("interpolated" in n and "14x14" in n and "10x10" in n for n in small.weights.notes)
    assert small.embed(frames()).shape == (1, 384)


MAE_NAMES = [n for n in ZOO if layout_of(n) == "mae" and n.split("_vit_")[0] in ("tobo", "mae", "siammae")]


@pytest.mark.parametrize("name", MAE_NAMES)
def test_tobo_register_files_map_onto_a_register_vit_of_every_size(name):
    """``evalkit pretrain``'s ToBo with ``num_bottleneck=3``: every ToBo size builds timm's ViT with 2
    registers whose keys and shapes are the filtered file's (what the strict load checks); the other
    methods keep ``reg_token`` as a key their ViT lacks. On ``meta``: shapes only, no bytes."""
    spec = spec_of(name)
    with torch.device("meta"):
        plain = spec.build(spec.native_size).state_dict()
        dim = plain["cls_token"].shape[-1]
        ckpt = {"model": {**plain, "reg_token": torch.empty(1, 2, dim), "mask_token": torch.empty(1, 1, 8)},
                "args": argparse.Namespace(num_bottleneck=3)}
        sd, notes = spec.checkpoint_filter(ckpt, {})
        net = build_for_weights(spec, spec.native_size, sd)
    own = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    if name.startswith("tobo"):
        assert spec.arch_from_weights(sd) == {"reg_tokens": 2} and net.num_prefix_tokens == 3
        assert own == {k: tuple(v.shape) for k, v in sd.items()}
        assert sd["pos_embed"].shape[1] == plain["pos_embed"].shape[1] + 2 and any("2 register" in n for n in notes)
    else:
        assert set(sd) - set(own) == {"reg_token"}


def test_dinov2_at_its_native_resolution_is_not_interpolated(shared_dir):
    path, enc = written("dinov2", shared_dir)
    b = evalkit.create_backbone("dinov2", weights=str(path), input_size=518, resize=518)
    assert torch.equal(b.net.pos_embed, enc["pos_embed"])
    assert not any("interpolated" in n for n in b.weights.notes)


# ---- failures name the problem -----------------------------------------------------------------

FAILURE_CASES = ["tobo", "rsp", "dino", "mocov3", "simclr", "r3m", "mvp", "clip", "siglip"]


def _rewrite(path: Path, fn) -> Path:
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file, save_file

        sd = load_file(str(path))
        fn(sd)
        save_file(sd, str(path))
        return path
    with torch.serialization.safe_globals([argparse.Namespace]):
        ckpt = torch.load(path, weights_only=True)
    sd = ckpt
    for entry in ("model", "state_dict", "r3m"):
        if isinstance(ckpt, dict) and entry in ckpt:
            sd = ckpt[entry]
    fn(sd)
    torch.save(ckpt, path)
    return path


def _block_key(sd: dict) -> str:
    """A weight of the image encoder's first block (CLIP files hold a text tower under ``transformer.*``)."""
    keys = sorted(sd)
    if any(k.startswith(("visual.", "vision_model.")) for k in keys):
        keys = [k for k in keys if k.startswith(("visual.", "vision_model."))]
    return next(k for k in keys if ("blocks.0." in k or "layers.0." in k or "layer1.0.conv1" in k)
                and k.endswith("weight") and "text" not in k and sd[k].ndim >= 2)


@pytest.mark.parametrize("name", FAILURE_CASES)
def test_renamed_key_is_named(name, tmp_path):
    path, _ = write(name, tmp_path)
    renamed = {}

    def rename(sd):
        k = _block_key(sd)
        renamed["old"], renamed["new"] = k, k.replace("weight", "weight_renamed")
        sd[renamed["new"]] = sd.pop(k)

    _rewrite(path, rename)
    with pytest.raises(CheckpointError) as exc:
        evalkit.create_backbone(name, weights=str(path))
    msg = str(exc.value)
    assert "missing keys" in msg and "unexpected keys" in msg and "weight_renamed" in msg, msg


@pytest.mark.parametrize("name", FAILURE_CASES)
def test_wrong_shape_is_named(name, tmp_path):
    path, _ = write(name, tmp_path)
    bad = {}

    def reshape(sd):
        k = _block_key(sd)
        bad["k"] = k
        sd[k] = torch.zeros(sd[k].shape[0] + 1, *sd[k].shape[1:])

    _rewrite(path, reshape)
    with pytest.raises(CheckpointError) as exc:
        evalkit.create_backbone(name, weights=str(path))
    assert "shape mismatch" in str(exc.value), str(exc.value)


@pytest.mark.parametrize("name", ["tobo", "dino", "r3m", "clip"])
def test_missing_file_is_named(name, tmp_path):
    with pytest.raises(CheckpointError, match=r"weights file not found: .*nope\.pth"):
        evalkit.create_backbone(name, weights=str(tmp_path / "nope.pth"))


class _Boom:
    def __reduce__(self):
        return (os.system, (f"touch {os.environ['EVALKIT_PWNED']}",))


@pytest.mark.parametrize("name", ["tobo", "dino", "mocov3", "r3m"])
def test_code_running_pickle_is_refused(name, tmp_path, monkeypatch):
    marker = tmp_path / "pwned"
    monkeypatch.setenv("EVALKIT_PWNED", str(marker))
    torch.save({"model": {"x": torch.zeros(1)}, "args": _Boom()}, tmp_path / "evil.pth")
    with pytest.raises(CheckpointError, match="arbitrary unpickling"):
        evalkit.create_backbone(name, weights=str(tmp_path / "evil.pth"))
    assert not marker.exists()


def test_backbones_listing_measures_vit_s16():
    from evalkit.backbones.flops import backbone_table, measure

    m = measure("tobo")
    assert round(m.gmacs, 1) == 4.6 and 21.5e6 < m.params < 22.0e6 and m.embed_dim == 384
    assert round(measure("r3m").gmacs, 1) == 4.1
    lines = backbone_table(["tobo", "r3m", "clip", "random_vit_s16"])
    assert len(lines) == 5 and "4.60" in lines[1] and "resnet50" in lines[2]


def test_listing_prints_small_networks_readably():
    from evalkit.backbones.flops import backbone_table, format_gmacs, format_params

    line = backbone_table(["tiny_test"])[1]
    assert "33.4K" in line and "0.00014" in line, line
    assert format_params(21_665_664) == "21.7M" and format_params(512) == "512"
    assert format_gmacs(4.6) == "4.60" and format_gmacs(0.0) == "0.00" and format_gmacs(3e-6) == "3.0e-06"


# ---- embedding rules -------------------------------------------------------------------------------


def test_mean_pool_is_the_mean_of_the_normed_patch_tokens(shared_dir):
    path, enc = written("tobo", shared_dir)
    cls = evalkit.create_backbone("tobo", weights=str(path))
    mean = evalkit.create_backbone("tobo", weights=str(path), pool="mean")
    x = frames(2)
    with torch.no_grad():
        tokens = reference_net("tobo", enc).forward_features(mean.preprocessing(x))
    assert torch.allclose(mean.embed(x), tokens[:, 1:].mean(dim=1), atol=2e-4, rtol=1e-4)
    assert not torch.allclose(mean.embed(x), cls.embed(x))
    assert (cls.identity()["pool"], mean.identity()["pool"]) == ("cls", "mean")  # separate cache entries
    with pytest.raises(EvalkitError, match="unknown pool 'max'.*cls, mean"):
        evalkit.create_backbone("tobo", weights="random", pool="max")


# ---- what the unpickler allows ---------------------------------------------------------------------


def test_only_the_listed_benign_globals_are_unpickled(tmp_path):
    from evalkit.backbones.checkpoint import read_checkpoint

    ok = {"model": {"w": torch.ones(2)}, "args": argparse.Namespace(lr=1e-3, output_dir="./out")}
    torch.save(ok, tmp_path / "ok.pth")
    assert read_checkpoint(tmp_path / "ok.pth")["args"].lr == 1e-3
    torch.save({"model": {"w": torch.ones(2)}, "args": Path("out")}, tmp_path / "path.pth")
    with pytest.raises(CheckpointError, match=r"needs the global pathlib\.\w*Path.*argparse\.Namespace"):
        read_checkpoint(tmp_path / "path.pth")


def test_safetensors_read_whatever_the_suffix(tmp_path):
    from safetensors.torch import save_file

    from evalkit.backbones.checkpoint import read_checkpoint

    save_file({"w": torch.arange(4.0)}, str(tmp_path / "model.bin"))
    assert torch.equal(read_checkpoint(tmp_path / "model.bin")["w"], torch.arange(4.0))
    (tmp_path / "broken.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json")
    with pytest.raises(CheckpointError, match="broken.safetensors"):
        read_checkpoint(tmp_path / "broken.safetensors")


# ---- weights sources: local HTTP server, unreachable URL, offline ------------------------------------


@pytest.fixture
def home(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path / "home"))
    monkeypatch.delenv("EVALKIT_OFFLINE", raising=False)
    return tmp_path / "home"


def test_url_weights_download_to_evalkit_home_and_reach_the_backbone(server, home, shared_dir):
    import shutil

    from evalkit.backbones.sources import local_path
    from evalkit.fileio import sha256_file

    served, base = server
    path, enc = written("tobo", shared_dir)
    (served / "release").mkdir()
    shutil.copy(path, served / "release" / "tobo_vit_small.pth")
    url = f"{base}/release/tobo_vit_small.pth"
    b = evalkit.create_backbone("tobo", weights=url)
    dest = local_path(url)
    assert dest.is_file() and home in dest.parents
    assert b.weights.source == url and b.weights.sha256 == sha256_file(path)
    assert any(str(dest) in n for n in b.weights.notes)
    assert torch.equal(b.net.blocks[0].attn.qkv.weight, enc["blocks.0.attn.qkv.weight"])
    (served / "release" / "tobo_vit_small.pth").unlink()  # a second use reads the local copy
    assert evalkit.create_backbone("tobo", weights=url).weights.sha256 == b.weights.sha256
    with open(dest, "r+b") as f:  # a local copy that changed since it was downloaded is refused
        f.seek(-1, os.SEEK_END)
        last = f.read(1)
        f.seek(-1, os.SEEK_END)
        f.write(bytes([last[0] ^ 1]))
    with pytest.raises(CheckpointError, match="has sha256 .* but the published file has"):
        evalkit.create_backbone("tobo", weights=url)


def test_download_is_checked_against_the_published_sha256(server, home):
    import hashlib

    from evalkit.backbones.sources import local_path, resolve_weights

    served, base = server
    (served / "w.pth").write_bytes(b"weights bytes")
    right = hashlib.sha256(b"weights bytes").hexdigest()
    with pytest.raises(CheckpointError, match=f"downloaded {base}/w.pth has sha256 {right}, but the published"):
        resolve_weights(f"{base}/w.pth", sha256="0" * 64)
    dest = local_path(f"{base}/w.pth")
    assert not dest.exists() and not list(dest.parent.glob("*.part"))  # nothing kept
    got = resolve_weights(f"{base}/w.pth", sha256=right[:8])  # torchvision-style 8-digit prefix
    assert got.path == dest and got.sha256 == right and dest.read_bytes() == b"weights bytes"
    with pytest.raises(CheckpointError, match="bad published sha256"):
        resolve_weights(f"{base}/w.pth", sha256="f3")


def test_hf_uri_is_fetched_from_the_endpoint(server, home, monkeypatch):
    from evalkit.backbones.sources import resolve_weights

    served, base = server
    monkeypatch.setenv("HF_ENDPOINT", base)
    f = served / "owner" / "repo" / "resolve" / "v1.0" / "sub" / "model.safetensors"
    f.parent.mkdir(parents=True)
    f.write_bytes(b"hf bytes")
    got = resolve_weights("hf://owner/repo@v1.0/sub/model.safetensors")
    assert got.path == home / "weights" / "hf" / "owner" / "repo" / "v1.0" / "sub" / "model.safetensors"
    assert got.path.read_bytes() == b"hf bytes" and got.source == "hf://owner/repo@v1.0/sub/model.safetensors"


def test_unreachable_url_names_the_file_where_to_get_it_and_where_to_put_it(home):
    from evalkit.backbones.sources import local_path

    url = "https://127.0.0.1:9/release/x.pth"  # port 9 (discard): nothing listens
    with pytest.raises(CheckpointError) as exc:
        evalkit.create_backbone("tobo", weights=url)
    msg = str(exc.value)
    dest = local_path(url)
    assert "'x.pth'" in msg and f"Get it by hand from {url}" in msg and f"put it at {dest}" in msg, msg
    assert "unreachable" in msg and "backbone.weights=<local path>" in msg
    assert home in dest.parents and not dest.exists()


def test_offline_mode_never_downloads(server, home, monkeypatch):
    from evalkit.backbones.sources import local_path

    served, base = server
    (served / "w.pth").write_bytes(b"x")
    monkeypatch.setenv("EVALKIT_OFFLINE", "1")
    with pytest.raises(CheckpointError, match=f"offline mode is set.*put it at {local_path(base + '/w.pth')}"):
        evalkit.create_backbone("mae_vit_b16", weights=f"{base}/w.pth")


def test_published_file_on_disk_is_used_by_default_and_listed_as_local(home, tmp_path):
    import shutil

    from evalkit.backbones.flops import measure
    from evalkit.backbones.sources import local_path

    uri = spec_of("dino").published.uri
    assert measure("dino").present == "no"
    path, enc = write("dino", tmp_path)
    local_path(uri).parent.mkdir(parents=True)
    shutil.copy(path, local_path(uri))
    b = evalkit.create_backbone("dino")
    assert b.weights.source == uri and torch.equal(b.net.cls_token, enc["cls_token"])
    assert measure("dino").present == "yes"
