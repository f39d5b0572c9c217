"""What every update rule shares: the checked gradient step, and the base with its counter and state."""
from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.objectives import LossModule

from pg_torchrl.objectives.functional import explained_variance

__all__ = ["NonFiniteLossError", "gradient_step", "Update"]


class NonFiniteLossError(RuntimeError):
    """A loss term, gradient, parameter or evaluation return became NaN or infinite."""


def gradient_step(
    losses: TensorDictBase, optimizer: torch.optim.Optimizer, params: list[torch.nn.Parameter] | None = None,
    max_grad_norm: float | None = None, iteration: int | None = None,
) -> float:
    """Sum the ``loss_*`` terms, check each is finite, backprop, check the gradient norm is finite, clip
    at ``max_grad_norm`` (None: no clipping), step. ``params`` defaults to the optimizer's parameters.
    A non-finite term or gradient raises :class:`NonFiniteLossError` naming it (and ``iteration``, if
    given) before anything is stepped. Returns the gradient norm before clipping."""
    if params is None:
        params = [p for group in optimizer.param_groups for p in group["params"]]
    where = f" at iteration {iteration}" if iteration is not None else ""
    terms = {k: v for k, v in losses.items() if k.startswith("loss_")}
    total = sum(terms.values())
    if not torch.isfinite(total):  # one check for all: a non-finite term makes the sum non-finite
        # the culprit term, or the sum itself when finite terms overflow together
        name, value = next(((k, v) for k, v in terms.items() if not torch.isfinite(v).all()), ("the summed loss", total))
        raise NonFiniteLossError(f"{name} is {value.item()}{where}; stopped before the optimizer step")
    _zero_grad(optimizer)
    total.backward()
    norm = clip_grad_norm_(params, max_grad_norm)  # the norm before clipping (None: the norm alone)
    if not torch.isfinite(norm):
        raise NonFiniteLossError(
            f"the gradient norm of {' + '.join(terms)} is {norm.item()}{where}; stopped before the optimizer step"
        )
    optimizer.step()
    return float(norm)


def _zero_grad(optimizer: torch.optim.Optimizer) -> None:
    """``optimizer.zero_grad(set_to_none=True)``: a stock optimizer's gradients set to None directly (its
    method wraps the same loop in a profiler record and a dynamo guard: 15 µs a step against 2)."""
    if type(optimizer).zero_grad is not torch.optim.Optimizer.zero_grad:
        optimizer.zero_grad(set_to_none=True)
        return
    for group in optimizer.param_groups:
        for p in group["params"]:
            p.grad = None


def clip_grad_norm_(params: list[torch.nn.Parameter], max_norm: float | None) -> torch.Tensor:
    """``torch.nn.utils.clip_grad_norm_(params, max_norm)``: ``‖g‖ = ‖(‖g_i‖₂)_i‖₂`` over the gradients, each
    scaled in place by ``min(max_norm / (‖g‖ + 10⁻⁶), 1)``; returns ``‖g‖`` (``max_norm`` None: ``‖g‖`` alone,
    nothing scaled). Where every gradient is a CPU or CUDA tensor of one dtype on one device (a run's networks),
    torch's own ops are called directly, in its order — the same floats — without its grouping by device and
    dtype (twice a call, half its time on the small networks of A2C's 5-step batches); otherwise torch's
    functions."""
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.tensor(0.0)
    first = grads[0]
    if first.device.type not in ("cpu", "cuda") or any(
            g.device != first.device or g.dtype != first.dtype or g.is_sparse for g in grads):
        total = torch.nn.utils.get_total_norm(grads)
        if max_norm is not None:
            torch.nn.utils.clip_grads_with_norm_(params, max_norm, total)
        return total
    total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads, 2.0)), 2.0)
    if max_norm is not None:
        torch._foreach_mul_(grads, torch.clamp(float(max_norm) / (total + 1e-6), max=1.0))
    return total


class Update:
    """An update rule: ``update(batch) -> dict[str, float]`` on one collected ``[B, T]`` batch.

    Built from a loss, its optimizer(s) and plain keyword arguments; it knows no config. The advantages
    follow TorchRL's convention: a batch that already holds ``"advantage"`` (and ``"value_target"`` where
    the loss has a critic; the loss's ``tensor_keys``) is used as it is, otherwise ``estimator`` writes them
    into the batch — by default the loss's ``value_estimator``: the one set with
    ``loss.make_value_estimator(...)``, else the loss's default (GAE given a critic). (A collector built
    with ``return_same_td=True`` hands out one reused tensordict: delete ``"advantage"`` from it between
    batches, or the first batch's advantages are used again.) ``updates`` counts the batches it has been called on (the
    iteration that errors name, and what schedules read); ``state_dict()`` / ``load_state_dict()`` hold it
    with the optimizer state, so a resumed run continues. ``lr_schedule``: ``i ↦ factor`` on every parameter
    group's initial learning rate for the ``i``-th batch (0-based), as ``torch.optim.lr_scheduler.LambdaLR``;
    e.g. :func:`~pg_torchrl.updates.linear_schedule`. None: constant.
    """

    def __init__(self, loss: LossModule, optimizer: torch.optim.Optimizer, estimator=None,
                 lr_schedule: Callable[[int], float] | None = None):
        if lr_schedule is not None and not callable(lr_schedule):
            raise ValueError(f"lr_schedule must be a callable i -> factor or None, got {lr_schedule!r}")
        if estimator is not None and not callable(estimator):
            raise ValueError(f"estimator must be a value estimator module or None, got {estimator!r}")
        self.loss, self.optimizer = loss, optimizer
        self.estimator = estimator if estimator is not None else loss.value_estimator
        self.params = [p for group in optimizer.param_groups for p in group["params"]]  # clipped together
        self._loss_params = list(loss.parameters())  # checked finite after each update
        self.lr_schedule = lr_schedule
        self.initial_lrs = [group["lr"] for group in optimizer.param_groups]
        self.updates = 0

    def __call__(self, batch: TensorDictBase) -> dict[str, float]:
        if self.lr_schedule is not None:  # lr_i = lr_0 · schedule(i)
            factor = self.lr_schedule(self.updates)
            for group, lr in zip(self.optimizer.param_groups, self.initial_lrs):
                group["lr"] = lr * factor
        logs = self.step(batch, self.updates)
        self._check_parameters(self.updates)
        self.updates += 1
        return logs

    def _check_parameters(self, index: int) -> None:
        """Every parameter of the loss finite after the update (one fused max-norm per batch, non-finite only
        on a non-finite entry): a step that went non-finite mid-batch is caught by the next step's loss
        check, the last one here — before anything can be checkpointed."""
        params = self._loss_params
        with torch.no_grad():
            finite = not params or bool(torch.isfinite(torch.stack(torch._foreach_norm(params, float("inf")))).all())
        if not finite:
            named = [(f"{net}.{name}", p) for net in ("actor_network", "critic_network")
                     if getattr(self.loss, net, None) is not None
                     for name, p in getattr(self.loss, net).named_parameters()]
            bad = list(dict.fromkeys(name for name, p in named if not torch.isfinite(p).all()))
            bad = bad[:3] + [f"{len(bad) - 3} more"] * (len(bad) > 3)
            raise NonFiniteLossError(
                f"parameters {bad} became non-finite in the update of iteration {index + 1} (a step too large: "
                "learning rate, max_kl?); stopped, nothing of this iteration was saved")

    def compile(self, **options) -> Update:
        """``torch.compile`` what this rule's gradient steps run, in place: the loss's ``terms`` (its forward,
        and the backward that AOTAutograd derives from it); ``options`` go to ``torch.compile`` (e.g.
        ``backend=``, ``mode=``). The optimizer step and the gradient clipping stay eager. ε and β enter the
        graph as tensors, so their schedules recompile nothing; a new minibatch size compiles once more (then
        with dynamic shapes). Returns ``self``."""
        self.loss.terms = torch.compile(self.loss.terms, **options)
        return self

    def estimate(self, batch: TensorDictBase, *, force: bool = False) -> TensorDictBase:
        """Write ``"advantage"`` and ``"value_target"`` into ``batch`` with the estimator, unless the batch
        holds them already (and ``force`` is False): then they are used as they are. Returns ``batch``."""
        keys = self.loss.tensor_keys
        needed = [keys.advantage]
        if getattr(self.loss, "critic_network", None) is not None:
            needed.append(keys.value_target)
        if force or any(batch.get(k, None) is None for k in needed):
            self.estimator(batch)
        return batch

    def explained_variance(self, batch: TensorDictBase) -> float | None:
        """``1 − Var[R − V] / Var[R]`` over the whole batch, with the values ``V`` the estimator stored and its
        targets ``R`` (before this batch's gradient steps; Stable-Baselines3's ``train/explained_variance``), or
        None when the batch holds no values. The per-minibatch figures of a loss are noisier on small
        minibatches, and their mean is not the batch's."""
        keys = self.loss.tensor_keys
        value, target = batch.get(keys.value, None), batch.get(keys.value_target, None)
        if value is None or target is None or value.shape != target.shape:
            return None
        return float(explained_variance(value.detach(), target.detach()))

    def step(self, batch: TensorDictBase, index: int) -> dict[str, float]:
        """The update of the ``index``-th batch (0-based)."""
        raise NotImplementedError

    def start(self) -> None:
        """Called when a new collector starts (the envs were reset)."""

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(_groups_as(state["optimizer"], self.optimizer))
        self.updates = state["updates"]


def _groups_as(saved: dict, optimizer: torch.optim.Optimizer) -> dict:
    """``saved`` (an optimizer's ``state_dict``) with its parameter groups merged into ``optimizer``'s one group
    when it holds several with the same settings (a checkpoint of a version that kept one group per network
    at equal rates): the parameters keep their order and their state. Otherwise ``saved`` as it is."""
    groups = saved["param_groups"]
    if len(optimizer.param_groups) != 1 or len(groups) < 2:
        return saved
    settings = [{k: v for k, v in g.items() if k not in ("params", "initial_lr")} for g in groups]
    if any(s != settings[0] for s in settings[1:]):
        return saved  # different rates: the optimizer's own error says what differs
    merged = {**groups[0], "params": [i for g in groups for i in g["params"]]}
    return {**saved, "param_groups": [merged]}
