"""Protocol resolution: protocol file < suite section < task section < the user's overrides."""

from __future__ import annotations

from pathlib import Path

import pytest
from omegaconf import OmegaConf

from evalkit.config import resolve_protocol

PAPER = {"name": "paper", "demos": 25, "seeds": [0, 1], "train": {"unit": "epoch", "length": 100, "eval_every": 5}}
CONF = Path(__file__).resolve().parent.parent / "conf"
SUITE = {"name": "s", "protocols": {"paper": {"demos": 100, "tasks": {"long": {"train": {"length": 1000,
                                                                                       "eval_every": 25}}}}}}


def test_task_section_merges_over_the_suite_section():
    assert resolve_protocol(PAPER, SUITE).train.length == 100
    short = resolve_protocol(PAPER, SUITE, task="short")
    assert (short.demos, short.train.length, short.train.eval_every) == (100, 100, 5)
    long = resolve_protocol(PAPER, SUITE, task="long")
    assert (long.demos, long.train.length, long.train.eval_every) == (100, 1000, 25)


def test_user_overrides_win_over_the_task_section():
    p = resolve_protocol(OmegaConf.create(PAPER), OmegaConf.create(SUITE), ["train.length=7"], task="long")
    assert (p.train.length, p.train.eval_every) == (7, 25)


def test_trifinger_move_cube_trains_1000_epochs_in_paper():
    from evalkit.arguments import suite_node

    suite = OmegaConf.create(suite_node("trifinger"))
    paper = OmegaConf.load(CONF / "protocol" / "paper.yaml")
    assert resolve_protocol(paper, suite, task="reach_cube").train.length == 100
    move = resolve_protocol(paper, suite, task="move_cube")
    assert (move.train.length, move.train.eval_every) == (1000, 25)


def test_r3m_episode_seed_rule():
    # r3meval: the evaluation after 0-based BC epoch e runs episodes (seed + e) + i, i < 50
    from evalkit.config import EvalConfig, EvalPoint

    rule = EvalConfig(episodes=50, seed_mode="epoch")
    assert rule.episode_seeds(123, EvalPoint(epochs=26, steps=1014)) == [123 + 25 + i for i in range(50)]
    # CortexBench: sample_paths(base_seed=seed) at every evaluation, episode i seeded seed + i
    same = EvalConfig(episodes=25, seed_mode="same")
    assert same.episode_seeds(12345, EvalPoint(6, 588)) == same.episode_seeds(12345, EvalPoint(100, 9800)) \
        == list(range(12345, 12370))


def _suite_cases():
    from evalkit.envs import list_suites

    for name in list_suites():
        for protocol in ("paper", "quick"):
            yield pytest.param(name, protocol, id=f"{name}-{protocol}")


def _protocol_episode_seeds(suite_name: str, protocol_name: str) -> dict[int, set[int]]:
    """For every seed of the protocol's seed list, the episode seeds of all its evaluations (all tasks)."""
    from evalkit.arguments import suite_node
    from evalkit.envs import get_suite_class
    from evalkit.sweep import protocol_seeds

    suite_cfg = OmegaConf.create(suite_node(suite_name))  # the suite's own protocol data
    proto_cfg = OmegaConf.load(CONF / "protocol" / f"{protocol_name}.yaml")
    suite = get_suite_class(suite_name)()
    out: dict[int, set[int]] = {}
    for seed in protocol_seeds(proto_cfg, suite_cfg):
        episodes: set[int] = set()
        for task in suite.tasks:
            p = resolve_protocol(proto_cfg, suite_cfg, task=task)
            n = p.demos * suite.task_spec(task).horizon  # evalkit's demos run the whole horizon
            for point in p.train.plan(n).evaluations:
                episodes.update(p.eval.episode_seeds(seed, point))
        out[seed] = episodes
    return out


@pytest.mark.parametrize("suite_name, protocol_name", list(_suite_cases()))
def test_no_two_seeds_of_a_protocol_share_an_evaluation_episode(suite_name, protocol_name):
    # consecutive seeds with episodes seed + j (or seed + epoch + j) would share episodes, and the sweep's
    # confidence interval would be too narrow: every suite's protocol seed lists are spaced apart
    from evalkit.demos import DEMO_SEED_BASE

    per_seed = _protocol_episode_seeds(suite_name, protocol_name)
    seeds = sorted(per_seed)
    assert len(seeds) >= 3
    for i, a in enumerate(seeds):
        for b in seeds[i + 1:]:
            shared = per_seed[a] & per_seed[b]
            assert not shared, f"{suite_name} {protocol_name}: seeds {a} and {b} share episodes {sorted(shared)[:5]}"
        assert max(per_seed[a]) < DEMO_SEED_BASE  # never a demonstration's start


def test_every_suite_protocol_section_is_valid_protocol_data():
    """Each registered suite's values for each protocol (and each task section) resolve against
    ProtocolConfig; a field that is not one (a typo in a suite's data) is refused by name."""
    from evalkit.arguments import suite_node
    from evalkit.envs import get_suite_class, list_suites
    from evalkit.errors import EvalkitError

    for name in list_suites():
        node = suite_node(name)
        assert set(node["protocols"]) >= {"paper", "quick"}, name
        for protocol in node["protocols"]:
            generic = OmegaConf.load(CONF / "protocol" / f"{protocol}.yaml")
            for task in get_suite_class(name).tasks:
                resolved = resolve_protocol(generic, node, task=task)
                assert resolved.name == protocol
    bad = {"name": "s", "protocols": {"paper": {"demoz": 3}}}
    with pytest.raises(EvalkitError, match="demoz"):
        resolve_protocol(OmegaConf.load(CONF / "protocol" / "paper.yaml"), bad)


@pytest.mark.sim
def test_demo_max_steps_cuts_each_stored_demo_and_is_named(tmp_path, monkeypatch):
    import dataclasses

    from evalkit.backbones import create_backbone
    from evalkit.config import ProtocolConfig, check_override
    from evalkit.demos import ensure_demos
    from evalkit.envs import make_suite
    from evalkit.errors import EvalkitError, ValueRangeError
    from evalkit.policies.bc import BCPolicyConfig
    from evalkit.render import RenderSettings
    from evalkit.runner import CellSpec, check_cell

    assert "demo_max_steps" not in ProtocolConfig().as_dict()  # records and ids of whole-demo protocols as before
    with pytest.raises(ValueRangeError, match="protocol.demo_max_steps"):
        check_override("protocol.demo_max_steps", "0")
    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path))
    suite = make_suite("metaworld")
    whole = ensure_demos(suite, "button-press-topdown", 1, progress=False)
    cut = whole.first_steps(50)
    (a,), (b,) = whole.episodes, cut.episodes
    assert len(a.actions) == 500 and [len(b.states), len(b.actions), len(b.proprio)] == [50, 50, 50]
    assert (b.states == a.states[:50]).all() and (b.actions == a.actions[:50]).all() and b.seed == a.seed
    assert b.fingerprint() != a.fingerprint()  # frames and embeddings are cached apart
    assert cut.attempts == whole.attempts and b.metrics == a.metrics  # which demos are kept is unchanged
    assert cut.summary()["steps"] == 50 and whole.first_steps(None) is whole
    assert len(ensure_demos(suite, "button-press-topdown", 1, progress=False).episodes[0].actions) == 500  # stored whole

    def spec(protocol, **kw):
        return CellSpec(suite=suite, task="button-press-topdown", camera="top_cap2",
                        backbone=create_backbone("tiny_test", weights="random"), protocol=protocol,
                        reference_protocol=ProtocolConfig(), policy=BCPolicyConfig(), policy_name="mjrl",
                        render=RenderSettings(), seed=0, results_dir=tmp_path, **kw)

    quick = ProtocolConfig(name="quick")
    assert "demo_max_steps=50" in spec(dataclasses.replace(quick, demo_max_steps=50)).bench_id
    assert "demo_max_steps" not in spec(quick).bench_id
    # the paper protocol with a setting changed is not the paper protocol: the id says which
    assert "|protocol=paper(demo_max_steps=50)|" in spec(ProtocolConfig(demo_max_steps=50)).bench_id
    assert "|protocol=paper|" in spec(ProtocolConfig()).bench_id
    with pytest.raises(EvalkitError, match="protocol.demo_max_steps applies to the demos evalkit's expert records"):
        check_cell(spec(dataclasses.replace(quick, demo_max_steps=50), demos_path=tmp_path))
