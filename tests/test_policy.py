"""BC policy shapes, the flare history, and the training loop."""

from __future__ import annotations

import pytest
import torch

from evalkit.config import TrainConfig
from evalkit.policies.bc import BCPolicy, BCPolicyConfig, fuse_history, history_indices
from evalkit.train import BCDataset, train_bc


def test_cortexbench_shapes():
    cfg = BCPolicyConfig()  # (256, 256, 256), relu, flare over 3 frames
    p = BCPolicy(embed_dim=384, proprio_dim=4, action_dim=4, config=cfg)
    assert p.input_dim == 3 * 384 + 4
    assert isinstance(p.norm, torch.nn.BatchNorm1d) and p.norm.num_features == p.input_dim
    linears = [m for m in p.mlp if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(1156, 256), (256, 256), (256, 256), (256, 4)]
    out = p(torch.randn(8, 3, 384), torch.randn(8, 4))
    assert out.shape == (8, 4)


def test_r3m_shapes_and_last_linear_scale():
    torch.manual_seed(0)
    cfg = BCPolicyConfig(hidden=[256, 256], activation="tanh", history=1, fusion="none", init_scale=0.01,
                         init_scale_target="last_linear")
    p = BCPolicy(embed_dim=512, proprio_dim=9, action_dim=9, config=cfg)
    assert p.input_dim == 512 + 9
    torch.manual_seed(0)
    ref = BCPolicy(embed_dim=512, proprio_dim=9, action_dim=9, config=BCPolicyConfig(
        hidden=[256, 256], activation="tanh", history=1, fusion="none"))
    assert torch.allclose(p.mlp[-1].weight, ref.mlp[-1].weight * 0.01)
    assert torch.equal(p.norm.weight, ref.norm.weight)  # the BatchNorm untouched
    assert any(isinstance(m, torch.nn.Tanh) for m in p.mlp)


def _original_init_rule(source: str) -> tuple[str, float]:
    """Which parameters the originals' ``list(model.parameters())[-2:]`` x 1e-2 hits.

    mjrl's FCNetworkWithBatchNorm (CortexBench) builds its Linear layers, then its input
    BatchNorm; R3M's FCNetwork builds the BatchNorm first. The last two registered parameters
    are rebuilt here in that order, as the originals' modules would register them.
    """
    fc = torch.nn.ModuleList([torch.nn.Linear(8, 4), torch.nn.Linear(4, 2)])
    bn = torch.nn.BatchNorm1d(8)
    order = [fc, bn] if source == "mjrl" else [bn, fc]
    net = torch.nn.Module()
    for i, m in enumerate(order):
        net.add_module(f"m{i}", m)
    last_two = list(net.parameters())[-2:]
    if last_two[0] is bn.weight and last_two[1] is bn.bias:
        return "input_batchnorm", 0.01
    assert last_two[0] is fc[-1].weight and last_two[1] is fc[-1].bias
    return "last_linear", 0.01


@pytest.mark.parametrize("suite, source", [("metaworld", "mjrl"), ("dmc", "mjrl"), ("adroit", "mjrl"),
                                           ("franka_kitchen", "r3m"), ("trifinger", None)])
def test_each_suites_policy_starts_as_the_original(suite, source):
    # every suite's paper policy, built from the shipped configs, against the rule read off the original code
    from importlib import resources

    from omegaconf import OmegaConf

    from evalkit.config import policy_config
    from evalkit.envs import get_suite_class

    conf = resources.files("evalkit.conf")
    name = get_suite_class(suite).policy  # the policy the suite names (policy=auto)
    cfg = policy_config(OmegaConf.create(conf.joinpath(f"policy/{name}.yaml").read_text()))
    torch.manual_seed(0)
    p = BCPolicy(embed_dim=32, proprio_dim=4, action_dim=3, config=cfg)
    torch.manual_seed(0)
    default = BCPolicy(embed_dim=32, proprio_dim=4, action_dim=3, config=BCPolicyConfig(
        **{**cfg.__dict__, "init_scale": 1.0, "init_scale_target": "none"}))
    last, ref_last = p.mlp[-1], default.mlp[-1]
    if source is None:  # trifinger_vc's DeterministicPolicy: PyTorch's defaults, no BatchNorm
        assert isinstance(p.norm, torch.nn.Identity)
        assert all(torch.equal(a, b) for a, b in zip(p.state_dict().values(), default.state_dict().values()))
        return
    target, scale = _original_init_rule(source)
    if target == "input_batchnorm":  # CortexBench: gamma 0.01, beta 0, the last Linear at PyTorch's default
        assert torch.allclose(p.norm.weight, torch.full_like(p.norm.weight, 0.01)) and not p.norm.bias.any()
        assert torch.equal(last.weight, ref_last.weight) and torch.equal(last.bias, ref_last.bias)
    else:  # R3M: the last Linear's weight and bias x 0.01, the BatchNorm at gamma 1, beta 0
        assert torch.allclose(last.weight, ref_last.weight * scale) and torch.allclose(last.bias, ref_last.bias * scale)
        assert torch.equal(p.norm.weight, torch.ones_like(p.norm.weight))


def test_init_scale_target_is_checked():
    with pytest.raises(ValueError, match="unknown init_scale_target 'first'"):
        BCPolicy(4, 0, 2, BCPolicyConfig(hidden=[8], init_scale_target="first"))
    with pytest.raises(ValueError, match="needs batchnorm=true"):
        BCPolicy(4, 0, 2, BCPolicyConfig(hidden=[8], batchnorm=False, init_scale_target="input_batchnorm"))


def test_flare_fusion():
    e = torch.tensor([[[1.0, 2.0], [4.0, 6.0], [9.0, 12.0]]])  # e_{t-2}, e_{t-1}, e_t
    out = fuse_history(e, "flare")
    assert out.tolist() == [[3.0, 4.0, 5.0, 6.0, 9.0, 12.0]]  # [e1-e0, e2-e1, e2]
    assert fuse_history(e, "stack").tolist() == [[1.0, 2.0, 4.0, 6.0, 9.0, 12.0]]


def test_history_is_filled_with_first_frame_at_episode_start():
    idx = history_indices(torch.tensor([3, 5]), history=3)
    assert idx.tolist() == [[0, 0, 0], [0, 0, 1], [0, 1, 2], [3, 3, 3], [3, 3, 4]]


def test_training_reduces_loss_and_follows_schedule():
    torch.manual_seed(0)
    n, d = 300, 8
    emb = torch.randn(n, d)
    act = torch.tanh(emb[:, :2] * 2)
    data = BCDataset(emb, torch.zeros(n, 0), act, torch.tensor([100, 200, 300]))
    policy = BCPolicy(d, 0, 2, BCPolicyConfig(hidden=[64, 64]))
    calls = []
    cfg = TrainConfig(unit="epoch", length=30, batch_size=32, eval_every=10)
    out = train_bc(policy, data, cfg, seed=0, on_eval=calls.append, progress=False)
    assert [p.epochs for p in calls] == [10, 20, 30]
    assert calls[-1].steps == out["optimizer_steps"] == 30 * 10  # ceil(300 / 32) = 10 batches per epoch
    assert out["losses"][-1] < 0.3 * out["losses"][0]


def test_cortexbench_schedule_is_the_original_loops():
    # train_loop.py: `(epoch % 5 == 0 and epoch > 0) or epoch == epochs - 1`, 0-based, after that epoch
    cfg = TrainConfig(unit="epoch", length=100, eval_every=5, eval_offset=1)
    original = [e + 1 for e in range(100) if (e % 5 == 0 and e > 0) or e == 99]
    assert cfg.eval_points() == original == [6, 11, 16, 21, 26, 31, 36, 41, 46, 51, 56, 61, 66, 71, 76, 81, 86, 91,
                                             96, 100]
    # TriFinger's bc_finetune.py: one rollout before training, then `(outer_i + 1) % 5 == 0`
    tri = TrainConfig(unit="epoch", length=100, eval_every=5, eval_offset=0, eval_at_start=True).plan(3000)
    assert [p.epochs for p in tri.evaluations] == [0] + [i + 1 for i in range(100) if (i + 1) % 5 == 0]


def test_r3m_schedule_is_the_original_loop():
    # r3meval train_loop.py with 25 demos x 50 steps: epochs of int(1250 / 32) = 39 minibatches drawn with
    # replacement; evaluate after each epoch where `steps % 1000 < last_steps % 1000`; stop once steps > 20000
    cfg = TrainConfig(unit="step", length=20000, batch_size=32, sampling="replacement", eval_every=1000)
    plan = cfg.plan(25 * 50)
    evals, steps, epoch = [], 0, 0
    while True:
        last, steps = steps, steps + 1250 // 32
        if steps % 1000 < last % 1000:
            evals.append((epoch + 1, steps))
        if steps > 20000:
            break
        epoch += 1
    assert plan.batches_per_epoch == 39 and plan.epochs == epoch + 1 == 513
    assert [(p.epochs, p.steps) for p in plan.evaluations] == evals
    assert evals[0] == (26, 1014) and evals[-1] == (513, 20007) and len(evals) == 20


def test_training_draws_with_replacement_when_asked():
    # 10 samples, batch 4, replacement: floor(10 / 4) = 2 minibatches an epoch; shuffle: ceil = 3
    data = BCDataset(torch.randn(10, 3), torch.zeros(10, 0), torch.randn(10, 2), torch.tensor([10]))
    for sampling, per_epoch in (("replacement", 2), ("shuffle", 3)):
        cfg = TrainConfig(unit="epoch", length=3, batch_size=4, sampling=sampling, eval_every=0)
        out = train_bc(BCPolicy(3, 0, 2, BCPolicyConfig(hidden=[8])), data, cfg, 0, lambda p: None, progress=False)
        assert out["optimizer_steps"] == 3 * per_epoch


def test_eval_at_start_rolls_out_the_untrained_policy():
    data = BCDataset(torch.randn(20, 3), torch.zeros(20, 0), torch.randn(20, 2), torch.tensor([20]))
    policy = BCPolicy(3, 0, 2, BCPolicyConfig(hidden=[8]))
    seen = []
    cfg = TrainConfig(unit="epoch", length=2, batch_size=8, eval_every=1, eval_at_start=True)
    first = {k: v.clone() for k, v in policy.state_dict().items()}
    train_bc(policy, data, cfg, 0, lambda p: seen.append((p, all(torch.equal(first[k], v) for k, v in
                                                                 policy.state_dict().items()))), progress=False)
    assert [(p.epochs, p.steps, untouched) for p, untouched in seen] == [(0, 0, True), (1, 3, False), (2, 6, False)]
