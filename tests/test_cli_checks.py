"""What the command line checks before any work, and how fast it answers (issue 15, items 5, 6, 7,
11, 12, 13): writable folders, value ranges, misspelt keys, required keys, lazy imports, help
texts, ``--version``, ``check``, and ``bench embed``'s non-finite embeddings.

Most cases are usage errors that return before Hydra, torch or a simulator is imported, so the
subprocesses here take a fraction of a second each.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from evalkit.errors import EvalkitError, UnknownKeyError, UsageError, ValueRangeError

HEAVY = ("torch", "hydra", "mujoco", "metaworld", "gymnasium_robotics", "timm", "omegaconf")
"""Modules that a usage error, --help or --version must not import (they cost seconds)."""


def evalkit(*args: str, tmp_path: Path, env: dict | None = None, importtime: bool = False,
            timeout: int = 300) -> subprocess.CompletedProcess:
    e = {**os.environ, "EVALKIT_HOME": str(tmp_path / "home"), **(env or {})}
    cmd = [sys.executable, *(["-X", "importtime"] if importtime else []), "-m", "evalkit", *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, env=e, timeout=timeout)


def error_line(out: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in out.stderr.splitlines() if ln.strip() and not ln.startswith("import time:")]
    assert out.returncode == 2, (out.returncode, out.stdout[-2000:], out.stderr[-2000:])
    assert len(lines) == 1, out.stderr[-3000:]
    return lines[0]


def imported(out: subprocess.CompletedProcess) -> set[str]:
    """Top-level packages a ``-X importtime`` run imported."""
    names = set()
    for ln in out.stderr.splitlines():
        if ln.startswith("import time:") and "|" in ln:
            names.add(ln.rsplit("|", 1)[1].strip().split(".")[0])
    return names


# --- item 7: misspelt keys -------------------------------------------------------------------------

@pytest.mark.parametrize("arg, message", [
    ("protocl=quick", "unknown key 'protocl' (did you mean 'protocol'?)"),
    ("backbone.weigths=x", "unknown key 'backbone.weigths' (did you mean 'backbone.weights'?)"),
    ("+backbone.weigths=x", "unknown key 'backbone.weigths' (did you mean 'backbone.weights'?)"),  # Hydra's advice
    ("++protocl=quick", "unknown key 'protocl' (did you mean 'protocol'?)"),
    ("protocol.train.lenght=3", "unknown key 'protocol.train.lenght' (did you mean 'protocol.train.length'?)"),
    ("render.widht=64", "unknown key 'render.widht' (did you mean 'render.width'?)"),
    ("launcher.n_jobs=2", "it is a key of launcher=joblib"),  # a key of another launcher than the chosen one
])
def test_misspelt_keys_are_one_line_usage_errors(tmp_path, arg, message):
    out = evalkit("run", "backbone=tiny_test", "suite=metaworld", arg, tmp_path=tmp_path, importtime=True)
    assert message in error_line(out)
    assert not imported(out) & set(HEAVY), imported(out) & set(HEAVY)  # refused before Hydra starts


def test_valid_keys_pass_the_key_check():
    from evalkit.arguments import check_keys

    check_keys(["backbone=tobo", "backbone.weights=x", "protocol.eval.episodes=3", "+hydra.job.name=x",
                "hydra/launcher=basic", "suite=franka_kitchen", "suite.protocols.paper.demos=3", "~seeds",
                "launcher=joblib", "launcher.n_jobs=2", "policy=r3m", "policy.hidden=[64]", "seeds=protocol"])
    with pytest.raises(UnknownKeyError, match="did you mean 'seed'"):
        check_keys(["sed=3"])


def test_a_suite_protocol_key_the_suite_does_not_set_is_one_line_naming_the_protocols_key():
    """A suite's ``protocols`` node holds what its class sets (Hydra refuses anything else, in many lines)."""
    from evalkit.arguments import check_keys

    check_keys(["suite=franka_kitchen", "suite.protocols.paper.train.length=6"])  # Kitchen sets its own
    with pytest.raises(UnknownKeyError) as err:
        check_keys(["suite=metaworld", "suite.protocols.paper.train.length=6"])
    assert str(err.value) == ("unknown key 'suite.protocols.paper.train.length'; suite=metaworld sets no "
                              "train.length in its paper protocol; protocol.train.length=... sets the protocol's")
    with pytest.raises(UnknownKeyError, match="did you mean 'suite.protocols.paper.demos'"):
        check_keys(["suite=metaworld", "suite.protocols.paper.demoz=6"])


# --- item 6: ranges, checked at start, in one place -------------------------------------------------

@pytest.mark.parametrize("args, message", [
    (["run", "seed=abc"], "seed must be an integer in [0, 2147483647], got 'abc'"),
    (["run", "seed=1.5"], "seed must be an integer in [0, 2147483647], got 1.5"),
    (["run", "seed=0,1,x"], "seed must be an integer in [0, 2147483647], got 'x'"),  # every value of a sweep
    (["run", "protocol.demos=0"], "protocol.demos must be an integer >= 1, got 0"),
    (["run", "num_envs=-1"], "num_envs must be an integer >= 1 or null, got -1"),
    (["run", "render.width=7"], "render.width must be an integer in [16, 4096] or null, got 7"),
    (["run", "protocol.eval.episodes=0"], "protocol.eval.episodes must be an integer >= 1, got 0"),
    (["run", "protocol.crop_pct=1.5"], "protocol.crop_pct must be a number in (0, 1], got 1.5"),
    (["demos", "n=-1"], "n must be an integer >= 1 or null, got -1"),
])
def test_out_of_range_values_are_one_line_errors(tmp_path, args, message):
    cmd, *rest = args
    out = evalkit(cmd, "backbone=tiny_test", "suite=metaworld", *rest, tmp_path=tmp_path, importtime=True)
    assert error_line(out) == f"evalkit: error: {message}"
    assert not imported(out) & set(HEAVY)
    assert not (tmp_path / "home").exists() and not (tmp_path / "results").exists()  # nothing started


def test_validate_is_the_python_api_of_the_same_rules():
    import evalkit as package
    from evalkit.config import resolve_protocol, validate

    validate({"seed": 3, "num_envs": None, "render": {"width": 64, "height": None}, "protocol": {"demos": 1}})
    with pytest.raises(ValueRangeError, match=r"^seed must be an integer in \[0, 2147483647\], got 1.5$"):
        package.validate({"seed": 1.5})
    with pytest.raises(ValueRangeError, match="render.height must be an integer in"):
        validate({"render": {"height": 8}})
    proto = {"name": "paper", "demos": 25, "eval": {"episodes": 25}}
    # a suite's (or a task's) protocol section is checked too, once resolved
    suite = {"name": "s", "protocols": {"paper": {"tasks": {"t": {"eval": {"episodes": 0}}}}}}
    validate(protocol=resolve_protocol(proto, suite))
    with pytest.raises(ValueRangeError, match="protocol.eval.episodes must be an integer >= 1, got 0"):
        validate(protocol=resolve_protocol(proto, suite, task="t"))
    # TrainConfig.check is part of it
    with pytest.raises(EvalkitError, match="protocol.train.unit must be epoch or step"):
        validate(protocol=resolve_protocol({**proto, "train": {"unit": "week"}}, None))


def test_run_validates_the_composed_config_and_every_task_protocol(tmp_path, monkeypatch):
    """What the pre-Hydra check cannot see (a sweep function, a suite's section) is checked once composed."""
    from evalkit.api import validate_run
    from evalkit.arguments import compose_config

    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path / "home"))
    cfg = compose_config(["backbone=tiny_test", "suite=metaworld", "protocol=quick", "seed=abc"])
    with pytest.raises(ValueRangeError, match="seed must be an integer"):
        validate_run(cfg, [])
    cfg = compose_config(["backbone=tiny_test", "suite=metaworld", "protocol=quick"])
    assert validate_run(cfg, ["demos=1"]).demos == 1
    with pytest.raises(ValueRangeError, match="protocol.demos must be an integer >= 1, got 0"):
        validate_run(cfg, ["demos=0"])  # the suite's quick section sets demos; the user's override wins


# --- item 11: run needs backbone= and suite= --------------------------------------------------------

@pytest.mark.parametrize("args, missing", [
    (["run"], "missing: backbone=, suite="),
    (["run", "suite=metaworld"], "missing: backbone="),
    (["run", "protocol=quick", "task=hammer"], "missing: backbone=, suite="),
    (["demos"], "missing: suite="),
])
def test_run_and_demos_do_not_start_on_defaults(tmp_path, args, missing):
    out = evalkit(*args, tmp_path=tmp_path, importtime=True)
    line = error_line(out)
    assert missing in line and "e.g. python -m evalkit" in line
    assert not imported(out) & set(HEAVY)
    assert not (tmp_path / "results").exists() and not (tmp_path / "home").exists()


def test_names_are_still_checked_before_the_required_keys(tmp_path):
    out = evalkit("run", "suite=metaworld", "task=nope", tmp_path=tmp_path)
    assert "unknown metaworld task 'nope'" in error_line(out)


# --- item 5: results_dir and EVALKIT_HOME, before any work ------------------------------------------

def test_results_dir_that_is_a_file_is_refused_before_any_work(tmp_path):
    blocker = tmp_path / "results.txt"
    blocker.write_text("not a folder\n")
    out = evalkit("run", "backbone=tiny_test", "suite=metaworld", "task=button-press-topdown", "protocol=quick",
                  f"results_dir={blocker}", tmp_path=tmp_path, importtime=True)
    line = error_line(out)
    assert "results_dir" in line and str(blocker) in line and "not a folder" in line
    assert not ({"mujoco", "metaworld"} & imported(out))  # refused before the simulator, demos or rendering
    assert not list((tmp_path / "home").rglob("*.npz")) and blocker.read_text() == "not a folder\n"


@pytest.mark.parametrize("what", ["results_dir", "EVALKIT_HOME"])
def test_check_folders_refuses_a_file(tmp_path, monkeypatch, what):
    from evalkit.api import check_folders

    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv("EVALKIT_HOME", str(blocker if what == "EVALKIT_HOME" else tmp_path / "home"))
    with pytest.raises(EvalkitError, match=f"^{what} .*not a folder"):
        check_folders(blocker if what == "results_dir" else tmp_path / "res")
    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path / "new" / "home"))
    check_folders(tmp_path / "new" / "res")  # missing folders are created
    assert (tmp_path / "new" / "res").is_dir() and (tmp_path / "new" / "home").is_dir()


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_results_dir_is_refused_and_read_only_cache_is_allowed(tmp_path, monkeypatch, capsys):
    from evalkit.api import check_folders

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        monkeypatch.setenv("EVALKIT_HOME", str(tmp_path / "home"))
        with pytest.raises(EvalkitError, match="results_dir .* not writable"):
            check_folders(ro)
        monkeypatch.setenv("EVALKIT_HOME", str(ro))  # a frozen shared cache is still read
        check_folders(tmp_path / "res")
        assert "read-only" in capsys.readouterr().err
    finally:
        ro.chmod(0o755)


# --- item 12: start-up, help, --version --------------------------------------------------------------

def test_import_evalkit_is_lazy():
    code = ("import sys, evalkit; heavy = [m for m in %r if m in sys.modules]; assert not heavy, heavy; "
            "assert callable(evalkit.make_suite) and 'torch' not in sys.modules; "
            "assert callable(evalkit.create_backbone) and 'torch' in sys.modules; print('ok')") % (HEAVY,)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["run", "--help"], ["demos", "--help"],
                                  ["list", "--help"], ["check", "--help"], ["nope"]])
def test_help_version_and_usage_errors_import_nothing_heavy(tmp_path, args):
    out = evalkit(*args, tmp_path=tmp_path, importtime=True)
    assert out.returncode in (0, 2), out.stderr[-2000:]
    assert not imported(out) & set(HEAVY), imported(out) & set(HEAVY)


def test_version_prints_version_and_commit(tmp_path):
    from evalkit import __file__ as package_file, __version__

    out = evalkit("--version", tmp_path=tmp_path)
    assert out.returncode == 0, out.stderr
    line = out.stdout.strip()
    assert line.startswith(f"evalkit {__version__} (commit ")
    checkout = subprocess.run(["git", "-C", str(Path(package_file).parent), "rev-parse", "HEAD"],
                              capture_output=True, text=True)
    if checkout.returncode == 0:  # a source checkout: the commit is git's
        assert checkout.stdout.strip() in line
    else:
        assert re.search(r"commit ([0-9a-f]{40}|unknown)", line)


@pytest.mark.parametrize("cmd", ["run", "demos", "list", "backbones", "check", "report", "bench"])
def test_every_command_has_a_help_text(tmp_path, cmd):
    out = evalkit(cmd, "--help", tmp_path=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    text = out.stdout
    assert f"python -m evalkit {cmd}" in text
    assert "powered by Hydra" not in text and "== Config" not in text and "_self_" not in text  # no config dump
    if cmd in ("run", "demos", "list", "backbones", "check"):
        assert text.startswith(f"usage: python -m evalkit {cmd}") and "example" in text
    if cmd == "run":
        for key in ("backbone=", "suite=", "task=", "protocol=", "seed=", "results_dir="):
            assert key in text


def test_adroit_notice_is_not_printed_without_adroit():
    pytest.importorskip("farama_notifications")
    if __import__("importlib.util").util.find_spec("gymnasium_robotics") is None:
        pytest.skip("gymnasium-robotics not installed")
    code = "import sys; from evalkit.api import quiet_unused_notices; quiet_unused_notices([sys.argv[1]]); " \
           "import gymnasium_robotics"
    for suite, shown in (("franka_kitchen", False), ("adroit", None)):
        out = subprocess.run([sys.executable, "-c", code, suite], capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr[-2000:]
        if shown is False:
            assert "AdroitHand" not in out.stderr, out.stderr


# --- check: the install self-test ----------------------------------------------------------------------

def test_check_reports_each_check_and_fails_naming_it(monkeypatch, capsys):
    import evalkit.selfcheck as cli

    monkeypatch.setattr(cli, "_check_gl", lambda backend: (_ for _ in ()).throw(EvalkitError("no GL here")))
    monkeypatch.setattr(cli, "_check_backbone", lambda: "embeds")
    monkeypatch.setattr(cli, "_check_folders", lambda results_dir: "writable")
    assert cli.cmd_check([]) == 1
    out = capsys.readouterr()
    assert "folders   ok: writable" in out.out and "gl        FAILED: EvalkitError: no GL here" in out.out
    assert "cell      FAILED: not run (needs the GL backend)" in out.out
    assert "2 of 4 checks failed: gl, cell" in out.err
    with pytest.raises(UsageError):
        cli.cmd_check(["verbose"])
    with pytest.raises(UnknownKeyError, match="did you mean 'results_dir'"):
        cli.cmd_check(["result_dir=x"])


@pytest.mark.slow
@pytest.mark.sim
def test_check_passes_on_a_working_install(tmp_path, gl_backend):
    out = evalkit("check", f"render.backend={gl_backend}", f"results_dir={tmp_path / 'res'}", tmp_path=tmp_path,
                  timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr[-3000:]
    for name in ("folders", "gl", "backbone", "cell"):
        assert re.search(rf"^  {name} +ok: ", out.stdout, re.M), out.stdout
    assert "all 4 checks passed" in out.stdout
    assert not list((tmp_path / "res").rglob("*.json"))  # the tiny cell ran in temporary folders


# --- item 13: bench embed's NaN cosine -----------------------------------------------------------------

def test_bench_embed_refuses_non_finite_embeddings(monkeypatch):
    import torch

    import evalkit.backbones
    from evalkit.bench import bench_embed
    from evalkit.errors import NonFiniteError

    real = evalkit.backbones.create_backbone

    def nan_backbone(*args, **kwargs):  # NaN weights, as a NaN checkpoint that loads would give
        model = real(*args, **kwargs)
        with torch.no_grad():
            for p in model.net.parameters():
                p.fill_(float("nan"))
        return model

    monkeypatch.setattr(evalkit.backbones, "create_backbone", nan_backbone)
    with pytest.raises(NonFiniteError, match=r"tiny_test .*non-finite embeddings in fp32: 4 of 4 images"):
        bench_embed(["backbone=tiny_test", "images=4", "batch=2"])
