"""``evalkit bench``: both variants measured in one run, their figures and the ratio printed."""

from __future__ import annotations

import re

import pytest

from evalkit.bench import bench_embed, bench_render
from evalkit.errors import EvalkitError


def _rows(lines: list[str]) -> list[list[str]]:
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines if ln.startswith("| ") and "---" not in ln]


@pytest.mark.sim
def test_bench_render_measures_both_settings_on_real_frames(gl_backend):
    pytest.importorskip("metaworld")
    lines = bench_render(["suite=metaworld", "task=hammer", "frames=2", "width=32", "height=32",
                          f"backend={gl_backend}"])
    header, *rows = _rows(lines)
    assert header[:4] == ["suite", "task", "camera", "settings"]
    assert [r[3] for r in rows] == ["evalkit (32x32-nosh-norefl-ms0)", "MuJoCo defaults (32x32-sh-refl-ms4)"]
    for r in rows:
        assert r[:3] == ["metaworld", "hammer", "top_cap2"]
        render_fps, total_fps, frame_std = map(float, r[4:7])
        assert render_fps > 0 and 0 < total_fps <= render_fps and frame_std > 0  # frames vary: not black
    (ratio,) = [ln for ln in lines if ln.startswith("metaworld: ")]
    measured = float(rows[0][4]) / float(rows[1][4])
    shown = float(re.search(r"render ([0-9.]+)x as many", ratio).group(1))
    assert shown == pytest.approx(measured, rel=0.05, abs=0.051) and "WARNING" not in ratio


@pytest.mark.sim
def test_bench_render_without_suite_covers_every_installed_mujoco_suite(gl_backend):
    from evalkit.envs import get_suite_class, list_suites, make_suite
    from evalkit.errors import EvalkitError

    def installed(name):
        try:
            make_suite(name).check_available()
            return True
        except EvalkitError:
            return False

    expected = {s for s in list_suites() if get_suite_class(s).uses_gl and installed(s)}
    lines = bench_render(["frames=1", "width=24", "height=24", f"backend={gl_backend}"])
    _, *rows = _rows(lines)
    assert {r[0] for r in rows} == expected and len(rows) == 2 * len(expected)
    assert "trifinger" not in {r[0] for r in rows}  # pybullet's renderer: nothing to compare


def test_bench_embed_compares_fp32_and_bf16_on_the_same_images():
    lines = bench_embed(["backbone=tiny_test", "images=6", "batch=4", "batch1_images=2"])
    header, *rows = _rows(lines)
    assert header == ["precision", "batch", "images/s", "GEMM ceiling images/s", "fraction of the ceiling",
                      "achieved GFLOP/s", "ceiling GFLOP/s"]
    assert [(r[0], r[1]) for r in rows] == [("fp32", "1"), ("fp32", "4"), ("bf16", "1"), ("bf16", "4")]
    for r in rows:  # images/s, the ceiling, and the fraction is their ratio
        rate, top = float(r[2]), float(r[3])
        assert rate > 0 and top > 0
        assert abs(float(r[4].rstrip("%")) - 100 * rate / top) <= 0.5 + 0.01 * 100 * rate / top
    ratio_line = next(ln for ln in lines if ln.startswith("bf16 embeds"))
    m = re.search(r"bf16 embeds ([0-9.]+)x .* min ([0-9.]+), mean ([0-9.]+)", ratio_line)
    assert m and float(m.group(1)) > 0
    assert 0.99 < float(m.group(2)) <= float(m.group(3)) <= 1.0 + 1e-6  # bf16 autocast keeps the embedding
    # it says what precision=auto picks here, and warns exactly when bf16 was the slower one
    fp32, bf16 = (float(r[2]) for r in rows if r[1] == "4")
    assert re.fullmatch(r"precision=auto picks (fp32|bf16) here: bf16 GEMM .* GFLOP/s vs fp32 .*", lines[-1])
    assert any(ln.startswith("WARNING: bf16 is slower than fp32") for ln in lines) == (bf16 < fp32)


@pytest.mark.parametrize("name", ["tiny_test", "random_vit_s16"])
def test_the_ceiling_counts_every_matrix_product_of_the_forward_pass(name):
    """The GEMMs recorded for the ceiling hold exactly the FLOPs PyTorch's own counter finds in the
    same forward pass. The products of timm's fused attention are counted from its SDPA call; the
    counter sees them only with the fused attention off (its matrix products then run one by one)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from evalkit.backbones import create_backbone
    from evalkit.gemm_ceiling import Gemm, ceiling, gemm_calls

    model = create_backbone(name, weights="random", precision="fp32", batch_size=2)
    size = model.preprocessing.input_size
    images = torch.zeros(2, 3, size, size, dtype=torch.uint8)
    calls = gemm_calls(model, images)
    counter = FlopCounterMode(display=False)
    for m in model.modules():
        if hasattr(m, "fused_attn"):
            m.fused_attn = False
    with counter:
        model.embed(images)
    assert sum(g.flops for g in calls) == counter.get_total_flops() > 0
    if name == "random_vit_s16":  # 12 blocks of qkv, attention's two products, proj, fc1, fc2; the patch conv
        assert len(calls) == 12 * 6 + 1
        assert Gemm(1, 2 * 197, 384, 1152) in calls and Gemm(1, 2 * 197, 384, 1536) in calls
        assert Gemm(12, 197, 64, 197) in calls and Gemm(1, 2 * 196, 768, 384) in calls
    else:
        top = ceiling(calls, 2, "fp32")
        assert top.seconds > 0 and top.shapes == len(set(calls)) and top.flops == counter.get_total_flops()


def test_precision_auto_is_resolved_by_a_probe_and_recorded():
    from evalkit.backbones import create_backbone
    from evalkit.backbones.precision import BF16_MARGIN, resolve_precision

    chosen, probe = resolve_precision("auto", "cpu")
    assert chosen == ("bf16" if probe["bf16_gflops"] >= BF16_MARGIN * probe["fp32_gflops"] else "fp32")
    assert resolve_precision("bf16") == ("bf16", None) and resolve_precision("fp32") == ("fp32", None)
    model = create_backbone("tiny_test", weights="random", precision="auto")
    assert model.precision == chosen and model.precision_choice == {"requested": "auto", "probe": probe}
    assert model.identity()["precision"] == chosen  # the cache key holds what was used, never "auto"
    with pytest.raises(EvalkitError, match="unknown precision 'fp16'"):
        create_backbone("tiny_test", weights="random", precision="fp16")


def test_precision_probe_keeps_each_precisions_best_of_interleaved_trials(monkeypatch):
    """Load from another process slows some trials down: it must not flip the choice.

    (One 50 ms wall-clock probe under load read bf16's 2.2x as 1.07x.)"""
    import torch

    from evalkit.backbones import precision

    seen = []

    def trial(x, w, sync, clock):  # the real GEMM runs above; here, a load lands on the first rounds' bf16 trials
        seen.append(x.dtype)
        if x.dtype == torch.float32:
            return 80.0
        return 60.0 if len(seen) <= 6 else 180.0

    monkeypatch.setattr(precision, "_trial", trial)
    rates = precision._time_gemms(torch.device("cpu"))
    assert seen[:4] == [torch.float32, torch.bfloat16] * 2  # alternating, so a load hits both alike
    assert len(seen) == 2 * precision._PROBE_TRIALS and rates == {"fp32": 80.0, "bf16": 180.0}
    precision._probe.cache_clear()
    try:
        assert precision.resolve_precision("auto", "cpu")[0] == "bf16"
    finally:
        precision._probe.cache_clear()  # the real probe again for later tests in this process


@pytest.mark.parametrize("args, words", [
    (["nope"], "unknown benchmark 'nope'"),
    (["render", "suite=trifinger"], "unknown MuJoCo-rendered suite 'trifinger'"),
    (["render", "frames=x"], "frames must be of type int, got 'x'"),
    (["render", "frames=0"], "frames must be an integer >= 1, got 0"),
    (["embed", "colour=red"], "unknown key 'colour'"),
    (["embed", "batchsize=4"], "unknown key 'batchsize' (did you mean 'batch'?)"),
])
def test_bench_errors_are_one_line(args, words, capsys):
    from evalkit.cli import main  # in this process: the arguments are checked before any work

    assert main(["bench", *args]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0], lines


def test_report_and_bench_read_arguments_with_the_grammar_of_run():
    """Hydra's override grammar for every command: lists as a,b or [a,b], quoting, null, types."""
    from evalkit.arguments import check_keys
    from evalkit.bench import parse
    from evalkit.errors import UnknownKeyError, UsageError
    from evalkit.report import parse_args

    assert parse_args(["backbone=a,b"]).backbone == parse_args(["backbone=[a,b]"]).backbone == ["a", "b"]
    assert parse_args(["benchmark='cam=top'", "confidence=0.9"]).benchmark == ["cam=top"]
    assert parse_args(["metric=null"]).metric is None and parse_args(["plots=false"]).plots is False
    render = parse("render", ["suite=[metaworld,dmc]", "frames=3", "task=hammer"])
    assert (render.suite, render.frames, render.task, render.width) == (["metaworld", "dmc"], 3, "hammer", 224)
    with pytest.raises(UsageError, match="quote a value that holds '='"):
        parse_args(["benchmark=cam=top"])
    # a misspelt key is the same error as run's, with the closest key
    for call in (lambda: parse_args(["results_dr=x"]), lambda: check_keys(["results_dr=x"])):
        with pytest.raises(UnknownKeyError, match=r"unknown key 'results_dr' \(did you mean 'results_dir'\?\)"):
            call()


@pytest.mark.sim
def test_bench_loop_measures_the_naive_loop_and_evalkits_side_by_side(gl_backend):
    pytest.importorskip("metaworld")
    from evalkit.bench_loop import bench_loop

    lines = bench_loop(["backbone=tiny_test", "episodes=2", "steps=2", "workers=[0,1]", f"backend={gl_backend}"])
    header, *rows = _rows(lines)
    assert header[:5] == ["loop", "precision", "workers", "env-steps/s", "x naive"]
    assert [(r[0].split(" ")[0], r[1], r[2]) for r in rows] == [
        ("naive", "fp32", "-"), ("evalkit", "fp32", "0"), ("evalkit", "fp32", "1"), ("evalkit", "bf16", "1")]
    rates = [float(r[3]) for r in rows]
    assert all(rate > 0 for rate in rates) and float(rows[0][4]) == 1.0
    for r in rows[1:]:
        assert float(r[4]) == pytest.approx(float(r[3]) / rates[0], rel=0.02, abs=0.01)
    assert any(ln.startswith("evalkit fp32 (best) / naive: ") for ln in lines)


def test_bench_scale_counts_the_paper_frames_and_projects_from_measured_rates(gl_backend):
    from evalkit.bench_scale import bench_scale, paper_load

    mw = paper_load("metaworld")  # 5 tasks x top_cap2 x 5 seeds x 20 evaluations x 25 episodes x 500 steps
    assert (mw.rollout_frames, mw.demo_frames, mw.cells) == (5 * 5 * 20 * 25 * 500, 5 * 25 * 500, 25)
    fk = paper_load("franka_kitchen")  # 5 tasks x 2 cameras x 4 seeds x 20 evaluations x 50 episodes x 50 steps
    assert (fk.rollout_frames, fk.cells) == (5 * 2 * 4 * 20 * 50 * 50, 40)
    lines = bench_scale(["suite=metaworld", "embed_rate=1000", "frames=3", "workers=10", f"backend={gl_backend}"])
    header, *rows = _rows(lines)
    assert header[:5] == ["suite", "cells", "rollout frames", "demo frames", "step + render frames/s per core"]
    (row, total) = rows
    core = float(row[4])
    assert core > 0
    frames = mw.rollout_frames + mw.demo_frames
    assert abs(float(row[5][:-2]) - frames / (10 * core) / 3600) <= 0.01  # the shown rate is rounded
    assert row[6] == f"{frames / 1000 / 3600:.2f} h"
    assert total[0] == "all" and lines[-1].startswith("bound: ")
