"""Every loss refuses what it cannot compute correctly: mis-shaped actions, stored log-probs, advantages and
value targets, and empty batches raise naming the key, the shape got and the shape needed."""
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torch.distributions import Categorical
from torchrl.modules import NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator

from pg_torchrl.objectives import A2CLoss, KLPenaltyLoss, PPOClipLoss, ReinforceLoss, TRPOLoss

N = 6
LOSSES = [ReinforceLoss, A2CLoss, TRPOLoss, PPOClipLoss, KLPenaltyLoss]
READS_LOG_PROB = {TRPOLoss, PPOClipLoss, KLPenaltyLoss}


def discrete():
    actor = ProbabilisticActor(TensorDictModule(nn.Linear(4, 3), ["observation"], ["logits"]), in_keys=["logits"],
                               distribution_class=Categorical, return_log_prob=True)
    return actor


def continuous(dist_class=torch.distributions.Normal):
    net = nn.Sequential(nn.Linear(4, 4), NormalParamExtractor())
    return ProbabilisticActor(TensorDictModule(net, ["observation"], ["loc", "scale"]), in_keys=["loc", "scale"],
                              distribution_class=dist_class, return_log_prob=True)


def batch(actor):
    torch.manual_seed(0)
    with torch.no_grad():
        td = actor(TensorDict({"observation": torch.randn(N, 4)}, [N]))
    return td.update({"advantage": torch.randn(N, 1), "value_target": torch.randn(N, 1)})


def make(cls, actor):
    return cls(actor, ValueOperator(nn.Linear(4, 1), in_keys=["observation"]))


@pytest.mark.parametrize("cls", LOSSES)
def test_well_shaped_batches_pass(cls):
    for actor in (discrete(), continuous(), continuous(TanhNormal)):
        out = make(cls, actor)(batch(actor))
        assert torch.isfinite(out["loss_objective"])


@pytest.mark.parametrize("cls", LOSSES)
def test_categorical_action_with_a_trailing_one_is_refused(cls):
    actor = discrete()
    td = batch(actor)
    td.set("action", td["action"].unsqueeze(-1))  # [N, 1] for a Categorical: would broadcast to [N, N]
    with pytest.raises(ValueError, match=r"'action' has shape \[6, 1\].*Categorical.*needs \[6\]"):
        make(cls, actor)(td)


@pytest.mark.parametrize("cls", LOSSES)
def test_continuous_action_without_its_event_dim_is_refused(cls):
    actor = continuous()
    net = actor.module[0]
    net.module[0] = nn.Linear(4, 2)  # one action dim: loc, scale [N, 1]
    td = batch(actor)
    td.set("action", td["action"].squeeze(-1))  # [N] instead of [N, 1]
    with pytest.raises(ValueError, match=r"'action' has shape \[6\].*needs \[6, 1\]"):
        make(cls, actor)(td)


@pytest.mark.parametrize("cls", sorted(READS_LOG_PROB, key=lambda c: c.__name__))
def test_stored_log_prob_of_another_shape_is_refused(cls):
    actor = discrete()
    td = batch(actor)
    td.set("action_log_prob", td["action_log_prob"].unsqueeze(-1).expand(N, 3).clone())
    with pytest.raises(ValueError, match=r"'action_log_prob' has shape \[6, 3\]"):
        make(cls, actor)(td)
    td.set("action_log_prob", td["action_log_prob"][:, :1])  # [N, 1] is accepted
    make(cls, actor)(td)


@pytest.mark.parametrize("cls", LOSSES)
@pytest.mark.parametrize("key", ["advantage", "value_target"])
@pytest.mark.parametrize("shape", [(N,), (N, 2)])
def test_advantage_and_value_target_must_be_n_by_one(cls, key, shape):
    actor = discrete()
    td = batch(actor)
    td.set(key, torch.randn(shape))
    with pytest.raises(ValueError, match=rf"'{key}' has shape \[{', '.join(map(str, shape))}\], needs \[6, 1\]"):
        make(cls, actor)(td)


@pytest.mark.parametrize("cls", LOSSES)
def test_an_empty_batch_is_refused(cls):
    actor = discrete()
    with pytest.raises(ValueError, match="non-empty batch"):
        make(cls, actor)(batch(actor)[:0])
