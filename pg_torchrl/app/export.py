"""``pg-torchrl export``: a checkpoint's deterministic policy as a standalone file — raw observation in, the
env's action out — loadable without pg_torchrl (TorchScript and ``torch.export`` with torch alone, ONNX with
``onnxruntime``).

What is folded into the file, in order:

    (1) õ = (o − loc) / scale                                      env.normalize_obs (fitted ObservationNorm)
        õ = clip((o − μ) / √(σ² + ε), −c, c)                       env.running_obs_norm (frozen statistics)
    (2) the actor's modules, from "observation" to the distribution's parameters
    (3) a = argmax logits                                          Discrete actions (an int64 index)
        a = (high + low)/2 + (high − low)/2 · tanh(loc)            tanh_normal (TanhNormal's deterministic sample)
        a = clamp(loc, low, high)                                  normal_clipped (the env gets the clipped mean)
        a = loc                                                    normal

which is what ``pg-torchrl evaluate`` runs: the deterministic policy on the run's normalization, frozen, and
the action the env receives (tests/test_export.py compares the two on a thousand observations of the env).
"""
from __future__ import annotations

from pathlib import Path

import torch
from torch import nn
from torchrl.envs import ObservationNorm

from pg_torchrl.envs import RunningObsNorm

__all__ = ["FORMATS", "ExportedPolicy", "exported_policy", "export_policy"]

FORMATS = {"torchscript": ".pt", "exported": ".pt2", "onnx": ".onnx"}


class _FixedNorm(nn.Module):
    def __init__(self, loc: torch.Tensor, scale: torch.Tensor):
        super().__init__()
        self.register_buffer("loc", loc.detach().clone().float())
        self.register_buffer("scale", scale.detach().clone().float())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.loc) / self.scale  # eq. (1), fitted


class _RunningNorm(nn.Module):
    def __init__(self, norm: RunningObsNorm):
        super().__init__()
        self.register_buffer("mean", norm.mean.detach().clone())
        self.register_buffer("std", (norm.var + norm.epsilon).sqrt().detach().clone())
        self.clip = float(norm.clip)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        out = (obs.to(torch.float64) - self.mean) / self.std  # eq. (1), running statistics, frozen
        return out.clamp(-self.clip, self.clip).to(obs.dtype)


class _Action(nn.Module):
    """Eq. (3): the distribution's parameters → the env's action."""

    def __init__(self, kind: str, low: torch.Tensor | None = None, high: torch.Tensor | None = None):
        super().__init__()
        self.kind = kind
        if low is not None:
            self.register_buffer("low", low.detach().clone().float())
            self.register_buffer("high", high.detach().clone().float())

    def forward(self, params: dict[str, torch.Tensor]) -> torch.Tensor:
        if self.kind == "discrete":
            return params["logits"].argmax(-1)
        loc = params["loc"]
        if self.kind == "tanh_normal":
            return (self.high + self.low) / 2 + (self.high - self.low) / 2 * torch.tanh(loc)
        if self.kind == "normal_clipped":
            return torch.maximum(torch.minimum(loc, self.high), self.low)
        return loc


class ExportedPolicy(nn.Module):
    """``forward(observation [N, obs_dim] float32) -> action``: eqs. (1)–(3)."""

    def __init__(self, norm: nn.Module, steps: list[tuple[nn.Module, list[str], list[str]]], action: _Action):
        super().__init__()
        self.norm, self.action = norm, action
        self.steps = nn.ModuleList([module for module, _, _ in steps])
        self.keys = [(list(ins), list(outs)) for _, ins, outs in steps]

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        values = {"observation": self.norm(observation)}
        for module, (ins, outs) in zip(self.steps, self.keys):  # eq. (2)
            out = module(*[values[k] for k in ins])
            values.update(zip(outs, out if isinstance(out, tuple) else (out,)))
        return self.action(values)


def exported_policy(actor, obs_norm, *, continuous_distribution: str) -> ExportedPolicy:
    """The plain ``nn.Module`` for ``actor`` (a ``ProbabilisticActor`` whose modules are ``TensorDictModule``s
    over ``nn.Module``s and whose distribution is Categorical, TanhNormal or a Normal) and the run's
    observation normalization (None, an ``ObservationNorm`` or a :class:`~pg_torchrl.envs.RunningObsNorm`)."""
    from tensordict.nn import ProbabilisticTensorDictModule, TensorDictModule

    *modules, prob = list(actor.module)
    if not isinstance(prob, ProbabilisticTensorDictModule) or not all(isinstance(m, TensorDictModule) for m in modules):
        raise ValueError(f"cannot export {type(actor).__name__}: expected TensorDictModules followed by a "
                         "probabilistic module (a ProbabilisticActor)")
    steps = [(m.module, [_key(k) for k in m.in_keys], [_key(k) for k in m.out_keys]) for m in modules]
    spec = actor.spec["action"] if actor.spec is not None and "action" in actor.spec.keys() else None
    name = prob.distribution_class.__name__
    if name in ("Categorical", "OneHotCategorical", "MaskedCategorical"):
        action = _Action("discrete")
    elif name in ("TanhNormal", "IndependentNormal", "Normal"):
        if spec is None or not hasattr(spec, "space") or not hasattr(spec.space, "low"):
            raise ValueError(f"cannot export a {name} policy without a bounded action spec")
        low, high = spec.space.low.reshape(-1, spec.shape[-1])[0], spec.space.high.reshape(-1, spec.shape[-1])[0]
        kind = "tanh_normal" if name == "TanhNormal" else continuous_distribution
        action = _Action(kind if kind in ("tanh_normal", "normal_clipped") else "normal", low, high)
    else:
        raise ValueError(f"cannot export a policy with a {name} distribution (Categorical, TanhNormal, Normal)")
    if isinstance(obs_norm, RunningObsNorm):
        norm: nn.Module = _RunningNorm(obs_norm)
    elif isinstance(obs_norm, ObservationNorm):
        norm = _FixedNorm(obs_norm.loc, obs_norm.scale)
    else:
        norm = nn.Identity()
    return ExportedPolicy(norm, steps, action).eval()


def _key(key) -> str:
    if not isinstance(key, str):
        raise ValueError(f"cannot export a module reading or writing the nested key {key!r}")
    return key


def export_policy(checkpoint: str | Path, fmt: str, out: str | Path | None = None) -> tuple[Path, ExportedPolicy]:
    """Write ``checkpoint``'s deterministic policy as ``fmt`` (``torchscript``, ``exported``, ``onnx``) to
    ``out`` (default: ``policy<suffix>`` beside the checkpoint); returns the path and the module."""
    from pg_torchrl.app.trainer import trainer_from_checkpoint

    if fmt not in FORMATS:
        raise ValueError(f"--format must be one of {tuple(FORMATS)}, got {fmt!r}")
    trainer, _ = trainer_from_checkpoint(checkpoint, ["eval.episodes=1"])
    cfg = trainer.cfg
    policy = exported_policy(trainer.actor.cpu(), trainer.parts.eval_obs_norm,
                             continuous_distribution=cfg.model.continuous_distribution)
    obs_dim = int(trainer.eval_env.observation_spec["observation"].shape[-1])
    example = torch.zeros(4, obs_dim)
    run_dir = Path(checkpoint) if Path(checkpoint).is_dir() else Path(checkpoint).parent
    out = Path(out) if out is not None else run_dir / ("policy" + FORMATS[fmt])
    batch = torch.export.Dim("batch", min=1)
    with torch.no_grad():
        if fmt == "torchscript":
            torch.jit.trace(policy, example, check_trace=False).save(str(out))
        elif fmt == "exported":
            torch.export.save(torch.export.export(policy, (example,), dynamic_shapes=({0: batch},)), str(out))
        else:
            try:
                import onnx  # noqa: F401
                import onnxscript  # noqa: F401
            except ImportError:
                raise ImportError("--format onnx needs onnx and onnxscript: "
                                  "pip install -c constraints.txt -e '.[export]'") from None
            torch.onnx.export(policy, (example,), str(out), input_names=["observation"], output_names=["action"],
                              dynamic_shapes=({0: batch},), dynamo=True, verbose=False)
    return out, policy
