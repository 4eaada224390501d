"""The rollout-free probe: ridge R² on held-out episodes, its split and interval, and end to end
on real demos (the state oracle scores ~1, a random network far less; records are written and reused)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evalkit.errors import EvalkitError, ValueRangeError
from evalkit.probe import ProbeSettings, fit_ridge, probe, r2, split


def _episodes(rng, n, t, d, k, linear=True):
    a = rng.normal(size=(d, k))
    xs = [rng.normal(size=(t, d)) for _ in range(n)]
    ys = [(x @ a if linear else rng.normal(size=(t, k))) for x in xs]
    return xs, ys


def test_a_linear_state_is_recovered_and_an_unrelated_one_is_not():
    rng = np.random.default_rng(0)
    xs, ys = _episodes(rng, 10, 40, 6, 3)
    res = probe(xs, ys, ProbeSettings(bootstrap=200))
    assert res.r2 > 0.9999 and res.low > 0.9999 and res.high <= 1.0
    assert res.lam == min(ProbeSettings().lambdas)  # noise-free: the weakest regulariser validates best
    xs, ys = _episodes(rng, 10, 40, 6, 3, linear=False)
    res = probe(xs, ys, ProbeSettings(bootstrap=200))
    assert res.r2 < 0.05 and res.low <= res.r2 <= res.high
    assert res.train_episodes == 8 and res.test_episodes == 2 and res.frames == 400 and res.dims == 3


def test_ridge_equals_the_normal_equations_and_drops_constant_targets():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(50, 4))
    y = np.column_stack([x @ [1.0, -2.0, 0.5, 0.0] + 3.0, np.full(50, 7.0)])  # the second target never moves
    fit = fit_ridge(x, y, lam=0.1)
    assert list(fit.dims) == [0]
    z = (x - x.mean(0)) / x.std(0)
    t = (y[:, :1] - y[:, 0].mean()) / y[:, 0].std()
    expected = np.linalg.solve(z.T @ z / 50 + 0.1 * np.eye(4), z.T @ t / 50)
    np.testing.assert_allclose(fit.weights[:-1], expected, rtol=1e-10)
    # R² against the training mean: a perfect prediction is 1, predicting the mean is 0
    assert r2(fit, [x], [y]) == pytest.approx(1 - ((t - z @ expected) ** 2).sum() / (t ** 2).sum())


def test_the_split_holds_out_the_last_episodes_and_refuses_too_few():
    assert split(10, ProbeSettings()) == ([0, 1, 2, 3, 4, 5], [6, 7], [8, 9])
    assert split(4, ProbeSettings()) == ([0], [1], [2, 3])
    with pytest.raises(EvalkitError, match="cannot be split"):
        split(3, ProbeSettings())
    for bad in (ProbeSettings(holdout=1.0), ProbeSettings(val=0), ProbeSettings(lambdas=(0.0,)),
                ProbeSettings(bootstrap=10)):
        with pytest.raises(ValueRangeError):
            bad.check()


@pytest.mark.sim
def test_probe_end_to_end_on_real_demos(tmp_path, monkeypatch, gl_backend, capsys):
    """TriFinger reach_cube (5-step episodes), 8 demos: the state oracle's probe is ~1, a random network's far below."""
    from evalkit.arguments import compose_config
    from evalkit.probe import probe_config

    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path / "home"))

    def run(backbone: str, *more: str) -> dict:
        args = [f"backbone={backbone}", "suite=trifinger", "task=reach_cube", "protocol=quick",
                "protocol.demos=8", "render.width=32", "render.height=32", f"render.backend={gl_backend}",
                "camera=image_60" if backbone != "state" else "seed=0", f"results_dir={tmp_path / 'res'}",
                "probe.bootstrap=200", "progress=false", "num_workers=0", *more]
        (rec,) = probe_config(compose_config(args), ["demos=8"])
        return rec

    state = run("state")
    random_net = run("tiny_test")
    assert state["r2"] > 0.99 and state["r2_ci95"][0] > 0.99
    assert random_net["r2_ci95"][1] < state["r2_ci95"][0]  # the intervals do not overlap
    for rec in (state, random_net):
        assert rec["kind"] == "probe" and rec["episodes"] == {"train": 6, "test": 2} and rec["frames"] == 8 * 5
        assert rec["benchmark_id"].endswith("|probe=ridge-observation-v2")
        on_disk = json.loads(open(rec["_path"]).read())
        assert on_disk["r2"] == rec["r2"] and on_disk["backbone"]["name"] == rec["cell"]["backbone"]
    assert state["benchmark_id"] != random_net["benchmark_id"]
    again = run("tiny_test")
    assert again["_reused"] and again["r2"] == random_net["r2"]
    out = capsys.readouterr().out
    assert "trifinger/reach_cube [image_60] tiny_test: probe R²" in out and "(95% CI" in out


def test_probe_needs_backbone_and_suite_and_checks_its_keys(capsys):
    from evalkit import cli

    assert cli.main(["probe", "suite=metaworld"]) == 2
    assert "probe needs backbone=<name> and suite=<name> (missing: backbone=)" in capsys.readouterr().err
    assert cli.main(["probe", "backbone=state", "suite=metaworld", "probe.holdot=0.3"]) == 2
    assert "unknown key 'probe.holdot' (did you mean 'probe.holdout'?)" in capsys.readouterr().err


def test_the_report_has_a_probe_table_from_the_probe_records(tmp_path, capsys):
    from evalkit.report import main as report_main

    probes = tmp_path / "probes"
    probes.mkdir()

    def record(backbone, sha, task, r2, ci):
        return {"kind": "probe", "cell": {"suite": "metaworld", "task": task, "camera": "top_cap2",
                                          "backbone": backbone, "protocol": "quick"},
                "r2": r2, "r2_ci95": ci, "episodes": {"train": 8, "test": 2},
                "backbone": {"name": backbone, "weights_sha256": sha}}

    rows = [record("tobo_vit_t16", "a" * 64, "hammer", 0.61, [0.55, 0.66]),
            record("tobo_vit_t16", "b" * 64, "hammer", 0.30, [0.21, 0.37]),
            record("random_vit_s16", "c" * 64, "hammer", 0.25, [0.2, 0.3]),
            record("random_vit_s16", "c" * 64, "drawer-open", 0.4, [0.1, 0.5])]
    for i, rec in enumerate(rows):
        (probes / f"p{i}.json").write_text(json.dumps(rec))
    (probes / "bad.json").write_text(json.dumps({**rows[0], "r2": 3.0}))
    assert report_main([f"results_dir={tmp_path}", "out=null"]) == 0
    out = capsys.readouterr().out
    assert "Probe R² — metaworld (quick demos)" in out
    header = next(ln for ln in out.splitlines() if ln.startswith("| task |"))
    assert header == "| task | random_vit_s16 | tobo_vit_t16 (aaaaaaaa) | tobo_vit_t16 (bbbbbbbb) |"
    assert "| hammer [top_cap2] | 0.250 [0.200, 0.300] | 0.610 [0.550, 0.660] | 0.300 [0.210, 0.370] |" in out
    assert "| drawer-open [top_cap2] | 0.400 [0.100, 0.500] | — | — |" in out
    assert "skipped probe record" in out and "bad.json" in out and "r2: 3.0" in out
