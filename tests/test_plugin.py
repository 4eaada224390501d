"""A separately installed package becomes a backbone, with no edit to evalkit.

The example package ``examples/evalkit-example-backbone`` is built and installed for real
(:func:`plugin_helpers.install_example`) into a temporary directory that only the subprocesses
below have on their path. Each subprocess starts with a fresh registry, which finds the
plug-in through its ``evalkit.backbones`` entry point; nothing patches the registry.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, distributions, version
from pathlib import Path

import pytest

import evalkit
from plugin_helpers import install_example, run

NAME = "example_resnet18"


@pytest.fixture(scope="module")
def plugin(tmp_path_factory) -> dict[str, Path]:
    """The example package installed into a temporary ``site`` directory."""
    return install_example("evalkit-example-backbone", tmp_path_factory.mktemp("plugin"))


def test_the_installed_distribution_declares_the_entry_point(plugin):
    dists = [d for d in distributions(path=[str(plugin["site"])]) if d.metadata["Name"] == "evalkit-example-backbone"]
    assert len(dists) == 1
    eps = [ep for ep in dists[0].entry_points if ep.group == "evalkit.backbones"]
    assert [(ep.name, ep.value) for ep in eps] == [("example", "evalkit_example_backbone.resnet")]
    # This process does not have the distribution on its path, so it does not know the name
    # (unless someone installed the example into this environment, as the docs show).
    try:
        version("evalkit-example-backbone")
    except PackageNotFoundError:
        assert NAME not in evalkit.list_backbones()


def test_cli_lists_the_plugin_with_measured_figures(plugin):
    out = run(["-m", "evalkit", "backbones"], plugin).stdout
    lines = [ln for ln in out.splitlines() if ln.startswith(NAME + " ")]
    assert len(lines) == 1, out
    fields = lines[0].split()
    # name, architecture, params, GMACs, dim, input, local, weights
    # ResNet-18 at 224: 11.2M parameters without the classifier, 1.8 GMACs.
    assert fields[1] == "resnet18" and fields[2] == "11.2M" and round(float(fields[3]), 1) == 1.8, lines[0]
    assert fields[4] == "512" and fields[5] == "224" and fields[6] == "no", lines[0]
    assert fields[7] == "https://download.pytorch.org/models/resnet18-f37072fd.pth", lines[0]
    assert any(ln.startswith("tobo ") for ln in out.splitlines())  # the built-ins are still there


def test_create_backbone_embeds_in_the_plugins_own_tests(plugin):
    """The example's tests, run against the installed package: refusal, random, exact load, embed."""
    out = run(["-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"], plugin, cwd=plugin["src"]).stdout
    assert "6 passed" in out, out


def test_run_accepts_the_plugin_as_backbone(plugin):
    out = run(["-m", "evalkit", "run", "--cfg", "job", f"backbone={NAME}", "backbone.weights=random",
               "suite=metaworld", "protocol=quick"], plugin).stdout
    assert f"name: {NAME}" in out and "weights: random" in out, out
