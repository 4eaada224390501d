"""``python -m evalkit check``: the install self-test.

Four checks, each one line: the data folders are usable, the GL backend renders, a backbone
embeds, and the smallest real cell (demos, render, embed, train, roll out, record) runs in
temporary folders. Exit code 0 when all pass, else 1.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path

from evalkit.api import _check_writable, quiet_unused_notices
from evalkit.arguments import _closest, compose_config
from evalkit.errors import EvalkitError, UnknownKeyError, UsageError

CHECK_KEYS = ("render.backend", "results_dir")
CHECK_CELL = ["backbone=tiny_test", "suite=metaworld", "task=button-press-topdown", "protocol=quick",
              "render.width=64", "render.height=64", "progress=false"]
CHECK_PROTOCOL = ["demos=1", "eval.episodes=1", "train.length=1", "train.eval_every=1", "train.eval_offset=0",
                  "precision=fp32"]
"""``check``'s tiny cell: the smallest run of the real pipeline (demos, render, embed, train, roll out, record)."""


def _check_folders(results_dir: str) -> str:
    from evalkit.paths import evalkit_home

    home = evalkit_home()
    writable = _check_writable(home, "EVALKIT_HOME", allow_read_only=True)
    _check_writable(results_dir, "results_dir")
    home_note = "writable" if writable else "read-only: cached entries are read, nothing new can be cached"
    return f"EVALKIT_HOME {home} ({home_note}), results_dir {Path(results_dir).resolve()} (writable)"


def _check_gl(backend: str) -> str:
    import numpy as np

    from evalkit.envs import make_suite
    from evalkit.errors import MissingExtraError
    from evalkit.render import RenderSettings, check_gl

    settings = RenderSettings(width=64, height=64, backend=backend)
    check_gl(settings)  # a one-sphere scene: the backend loads and draws
    suite = make_suite("metaworld")
    try:
        suite.check_available()
    except MissingExtraError:
        return f"{backend}: a test scene renders non-constant frames (MetaWorld not installed: its scene not tried)"
    quiet_unused_notices(["metaworld"])
    env = suite.make_env("button-press-topdown", settings)
    try:
        env.reset(0)
        camera = suite.run_cameras()[0]
        frame = np.asarray(env.render(camera))
    finally:
        env.close()
    if frame.shape != (64, 64, 3) or float(frame.astype(np.float32).std()) == 0.0:
        raise EvalkitError(f"GL backend {backend} rendered a {'x'.join(map(str, frame.shape))} frame that is "
                           f"constant ({int(frame.min())}..{int(frame.max())}): the black-frame trap")
    return (f"{backend}: MetaWorld button-press-topdown [{camera}] at 64x64, pixel std "
            f"{float(frame.astype(np.float32).std()):.1f}")


def _check_backbone() -> str:
    import numpy as np
    import torch

    from evalkit.backbones import create_backbone

    model = create_backbone("tiny_test", weights="random", precision="fp32")
    size = model.preprocessing.input_size
    images = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (4, 3, size, size), dtype=np.uint8))
    emb = model.embed(images)
    if emb.ndim != 2 or emb.shape[0] != 4:
        raise EvalkitError(f"tiny_test embedded 4 images into shape {tuple(emb.shape)}, expected (4, D)")
    if not bool(torch.isfinite(emb).all()):
        raise EvalkitError("tiny_test embeddings hold NaN or inf")
    if float((emb[0] - emb[1]).abs().max()) == 0.0:
        raise EvalkitError("tiny_test embeds two different images identically")
    return f"tiny_test embeds 4 images of {size}x{size} into finite, distinct {emb.shape[1]}-d vectors"


def _check_cell(backend: str) -> str:
    import contextlib
    import io
    import math
    import tempfile

    from evalkit.api import run_config
    from evalkit.envs import make_suite
    from evalkit.render import configure_gl

    import torch

    configure_gl(backend)  # before the simulator imports MuJoCo
    make_suite("metaworld").check_available()  # MissingExtraError names the extra
    threads = torch.get_num_threads()
    with tempfile.TemporaryDirectory(prefix="evalkit-check-") as tmp:
        saved = os.environ.get("EVALKIT_HOME")
        os.environ["EVALKIT_HOME"] = str(Path(tmp) / "home")
        # One torch thread: the tiny network's per-step calls otherwise wait on thread hand-offs that
        # compete with the software GL renderer for the cores (5x slower rollouts on 2 cores).
        torch.set_num_threads(1)
        try:
            cfg = compose_config([*CHECK_CELL, f"render.backend={backend}", f"results_dir={Path(tmp) / 'results'}"])
            with contextlib.redirect_stdout(io.StringIO()):
                (rec,) = run_config(cfg, CHECK_PROTOCOL)
        finally:
            torch.set_num_threads(threads)
            if saved is None:
                os.environ.pop("EVALKIT_HOME", None)
            else:
                os.environ["EVALKIT_HOME"] = saved
        written = list((Path(tmp) / "results" / "runs").glob("*.json"))
    metric = rec["primary_metric"]
    value = rec["final"][metric]
    if not written or not rec.get("evaluations") or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise EvalkitError(f"the tiny cell wrote {len(written)} record(s) with final {metric} {value!r}")
    phases = ", ".join(f"{k} {v:.1f} s" for k, v in (rec.get("seconds") or {}).items() if isinstance(v, (int, float)))
    return (f"MetaWorld button-press-topdown, tiny_test, 1 demo, {len(rec['evaluations'])} evaluation(s) of "
            f"1 episode: final {metric} {value:.2f}, record written ({phases}; temporary folders, removed)")


def cmd_check(args: list[str]) -> int:
    """``evalkit check``: the install self-test; exit code 0 when every check passes, else 1."""
    opts: dict[str, str] = {}
    for tok in args:
        if "=" not in tok:
            raise UsageError(f"check: expected key=value, got '{tok}' (python -m evalkit check --help)")
        key, val = tok.split("=", 1)
        if key not in CHECK_KEYS:
            raise UnknownKeyError(key, _closest(key, CHECK_KEYS), CHECK_KEYS)
        opts[key] = val
    backend = opts.get("render.backend", "egl")
    results_dir = opts.get("results_dir", "./results")
    logging.getLogger("OpenGL").setLevel(logging.WARNING)
    failed: list[str] = []
    t_all = time.perf_counter()
    steps = [("folders", lambda: _check_folders(results_dir)), ("gl", lambda: _check_gl(backend)),
             ("backbone", _check_backbone), ("cell", lambda: _check_cell(backend))]
    from evalkit.cli import version_text

    print(f"{version_text()}: install self-test", flush=True)
    for name, fn in steps:
        t0 = time.perf_counter()
        if name == "cell" and "gl" in failed:
            failed.append(name)
            print(f"  {name:<9} FAILED: not run (needs the GL backend)", flush=True)
            continue
        try:
            detail, ok = fn(), True
        except Exception as exc:  # a self-test reports every failure as one line, whatever it is
            text = str(exc).strip().splitlines()
            detail, ok = f"{type(exc).__name__}: {text[0] if text else ''}", False
        if not ok:
            failed.append(name)
        print(f"  {name:<9} {'ok' if ok else 'FAILED'}: {detail} ({time.perf_counter() - t0:.1f} s)", flush=True)
    took = time.perf_counter() - t_all
    if failed:
        print(f"evalkit check: {len(failed)} of {len(steps)} checks failed: {', '.join(failed)} ({took:.1f} s)",
              file=sys.stderr, flush=True)
        return 1
    print(f"evalkit check: all {len(steps)} checks passed ({took:.1f} s)", flush=True)
    return 0
