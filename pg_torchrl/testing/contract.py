"""A contract check of a TorchRL ``LossModule``: what every loss must do whatever its mathematics (docs/testing.md).

Only torch, tensordict and torchrl are imported: it serves any TorchRL loss, ours or not.
"""
from __future__ import annotations

import copy
import dataclasses

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

from pg_torchrl.testing.gradient import _one_thread

__all__ = ["check_loss_contract"]

_CRITIC_TERMS = ("loss_critic", "loss_value")


def _run(loss, td: TensorDictBase, *, clone: bool = True) -> TensorDictBase:
    """One forward of a fresh copy of ``loss`` (stateful losses such as an adaptive KL coefficient are not
    advanced) on a clone of ``td`` (TorchRL's losses write their estimator's outputs into their input), with
    the global RNG forked and seeded (sampled entropies repeat; the caller's RNG is untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        return copy.deepcopy(loss)(td.clone() if clone else td)


def _loss_terms(out: TensorDictBase) -> dict[str, Tensor]:
    return {k: v for k, v in out.items() if isinstance(k, str) and k.startswith("loss_")}


def _same_terms(a: TensorDictBase, b: TensorDictBase) -> bool:
    ta, tb = _loss_terms(a), _loss_terms(b)
    return ta.keys() == tb.keys() and all(
        ta[k].shape == tb[k].shape and torch.allclose(ta[k].detach(), tb[k].detach(), rtol=1e-6, atol=1e-7,
                                                      equal_nan=True) for k in ta)


def _renamed(key, suffix: str = "_renamed"):
    return key + suffix if isinstance(key, str) else (*key[:-1], key[-1] + suffix)


def _locations(batch: TensorDictBase, key) -> list:
    """Where an accepted key lives in the batch: at the root, and/or under ``"next"`` (reward, done, ...)."""
    nested = (key,) if isinstance(key, str) else tuple(key)
    return [k for k in (nested, ("next", *nested)) if batch.get(k, None) is not None]


def _perturbed(x: Tensor) -> Tensor | None:
    if x.dtype == torch.bool:
        return ~x
    if x.is_floating_point():
        return x + 1.0
    return None  # integer entries (actions): no perturbation that is valid for every action space


def _networks(loss) -> tuple[dict[int, tuple[str, Tensor]], dict[int, tuple[str, Tensor]]]:
    """The actor's and critic's trainable tensors by identity: the modules' parameters and, for TorchRL's
    functional losses, their ``*_network_params``."""
    groups = []
    for prefix in ("actor", "critic"):
        found = {}
        net = getattr(loss, f"{prefix}_network", None)
        if isinstance(net, nn.Module):
            for n, p in net.named_parameters():
                found[id(p)] = (f"{prefix}_network.{n}", p)
        params = getattr(loss, f"{prefix}_network_params", None)
        if isinstance(params, TensorDictBase):
            for n, p in params.items(True, True):
                if isinstance(p, Tensor) and p.requires_grad:
                    n = n if isinstance(n, str) else ".".join(n)
                    found.setdefault(id(p), (f"{prefix}_network_params.{n}", p))
        groups.append(found)
    return groups[0], groups[1]


def _leaked(term: Tensor, params: list[tuple[str, Tensor]]) -> list[str]:
    """The names of ``params`` that ``term`` sends a nonzero gradient to."""
    if not params or not term.requires_grad:
        return []
    grads = torch.autograd.grad(term.sum(), [p for _, p in params], allow_unused=True, retain_graph=True)
    return [n for (n, _), g in zip(params, grads) if g is not None and bool(g.abs().sum() > 0)]


def check_loss_contract(loss, batch: TensorDictBase) -> list[str]:
    """Check that a ``LossModule`` keeps the contract a training loop relies on, on one ``batch``.

    Properties (an ``AssertionError`` names each one violated):

    - **input unchanged**: no entry of ``batch`` is modified or removed; new entries are allowed only for the
      estimator outputs (``advantage``, ``value_target``, ``value`` and ``("next", value)`` under the loss's
      key names), which TorchRL's losses write into their input when they run their estimator.
    - **finite scalar terms**: every ``loss_*`` entry is a finite 0-dim floating-point tensor.
    - **detached diagnostics**: no other entry requires grad.
    - **keys settable**: for every accepted key (``loss.tensor_keys``) present in the batch (at the root or
      under ``"next"``), renaming the entry in a copy of the batch and calling ``set_keys`` on a copy of the
      loss gives the same ``loss_*`` terms (the old name is no longer needed), and where changing the entry
      changed a ``loss_*`` term, changing it under the new name does too (it is read from there). A key the
      critic writes (``value``) is renamed in the critic's ``out_keys`` as well. Absent keys are skipped.
    - **critic gradient isolation**: the critic term (``loss_critic`` / ``loss_value``) sends no gradient to
      the actor's own parameters and the other ``loss_*`` terms none to the critic's. Parameters shared by
      actor and critic (a shared trunk) are exempt.
    - **inputs treated as constants**: the same, when the stored advantage carries gradient from the critic
      and the value target from the actor (values unchanged): the loss must detach both, as a hand-computed
      advantage outside ``torch.no_grad()`` would otherwise train the critic through the policy term.
    - **mis-shaped inputs raise**: the loss refuses (any exception) an action with an extra trailing dim
      (``[N, 1]`` for a Categorical ``[N]``), a stored log-probability ``[N, 2]``, an advantage ``[N]`` or
      ``[N, 2]`` instead of ``[N, 1]``, a value target likewise — each only where the loss reads the entry
      (changing it changes a ``loss_*`` term). A silently computed result is a violation. A flat ``[N]``
      batch is the strictest probe: on ``[E, H]`` a broadcast can fail by accident when ``E ≠ H``.

    Every run uses a fresh deep copy of ``loss`` with the global RNG forked and seeded, so neither ``loss``
    nor ``batch`` is changed. Returns notes on what was skipped and why.
    """
    with _one_thread():
        return _check_loss_contract(loss, batch)


def _check_loss_contract(loss, batch: TensorDictBase) -> list[str]:
    notes: list[str] = []
    violations: list[str] = []
    keys = loss.tensor_keys
    fields = {f.name: getattr(keys, f.name) for f in dataclasses.fields(keys)}
    value_key = fields.get("value", "state_value")
    estimator_outputs = {_as_tuple(k) for k in (fields.get("advantage"), fields.get("value_target"), value_key,
                                                ("next", *_as_tuple(value_key))) if k is not None}

    # input unchanged; the reference output
    probe, before = batch.clone(), batch.clone()
    out = _run(loss, probe, clone=False)
    if probe.batch_size != before.batch_size:
        violations.append(f"input unchanged: the batch size changed from {list(before.batch_size)} to "
                          f"{list(probe.batch_size)}")
    old_keys = {_as_tuple(k) for k in before.keys(True, True)}
    new_keys = {_as_tuple(k) for k in probe.keys(True, True)}
    for k in sorted(old_keys, key=str):
        if k not in new_keys:
            violations.append(f"input unchanged: the loss removed {_show(k)} from its input")
        elif not _equal(probe.get(k), before.get(k)):
            violations.append(f"input unchanged: the loss modified {_show(k)} in its input")
    for k in sorted(new_keys - old_keys, key=str):
        if k in estimator_outputs:
            notes.append(f"the loss wrote the estimator output {_show(k)} into its input (allowed)")
        else:
            violations.append(f"input unchanged: the loss added {_show(k)} to its input")

    # finite scalar terms, detached diagnostics
    terms = _loss_terms(out)
    if not terms:
        violations.append(f"finite scalar terms: the loss returned no loss_* entry (it has {sorted(out.keys())})")
    for k, v in terms.items():
        if not (isinstance(v, Tensor) and v.ndim == 0 and v.is_floating_point()):
            violations.append(f"finite scalar terms: {k} is not a 0-dim floating-point tensor "
                              f"(shape {list(getattr(v, 'shape', []))})")
        elif not torch.isfinite(v):
            violations.append(f"finite scalar terms: {k} = {float(v.detach())} is not finite")
    for k in out.keys(True, True):
        if not (isinstance(k, str) and k.startswith("loss_")) and out.get(k).requires_grad:
            violations.append(f"detached diagnostics: {_show(k)} requires grad (diagnostics must be detached)")

    # keys settable, and which entries the loss reads
    reads = {}
    for field, key in fields.items():
        if not isinstance(key, (str, tuple)):
            notes.append(f"key {field!r}: {key!r} is not a single key; skipped")
            continue
        locs = _locations(batch, key)
        if not locs:
            notes.append(f"key {field!r}: {key!r} is not in the batch; skipped")
            continue
        reads[field] = _reads(loss, batch, locs, out)
        renamed_batch = batch.clone()
        for loc in locs:
            renamed_batch.rename_key_(loc, _renamed(loc))
        renamed_loss = copy.deepcopy(loss)
        if field == "value" and _rename_critic_output(renamed_loss, key):
            notes.append("key 'value': renamed in the critic's out_keys too")
        setting = f"set_keys({field}={_renamed(key)!r}) with the entry renamed"
        try:
            renamed_loss.set_keys(**{field: _renamed(key)})
            renamed_out = _run(renamed_loss, renamed_batch)
        except Exception as e:  # noqa: BLE001 - any failure is the finding
            violations.append(f"keys settable: after {setting}, the loss raised {type(e).__name__}: {e}")
            continue
        if not _same_terms(renamed_out, out):
            violations.append(f"keys settable: after {setting}, the loss_* terms differ (the new name is not "
                              "read, or the old one is still needed)")
        elif reads[field] is True and not _reads(renamed_loss, renamed_batch, [_renamed(l) for l in locs], out):
            violations.append(f"keys settable: after {setting}, changing the renamed entry no longer changes "
                              "the loss (the new name is not read)")

    # critic gradient isolation, inputs treated as constants
    if not _networks(loss)[1]:
        notes.append("critic gradient isolation: the loss has no critic; skipped")
    else:
        violations += _isolation(loss, batch, fields, notes)

    # mis-shaped inputs raise
    for field, case, make in _mis_shapes(batch, fields):
        if field != "action" and reads.get(field) is not True:
            continue  # an entry the loss does not read need not be checked
        bad = batch.clone()
        try:
            bad.set(fields[field], make(bad.get(fields[field])))
        except Exception:  # noqa: BLE001 - a shape the batch itself cannot hold
            continue
        try:
            _run(loss, bad)
        except Exception:  # noqa: BLE001 - any refusal is right
            continue
        violations.append(f"mis-shaped input raises: {field} {case} was accepted silently")

    if violations:
        raise AssertionError(f"check_loss_contract({type(loss).__name__}): {len(violations)} violation(s):\n- "
                             + "\n- ".join(violations))
    return notes


def _as_tuple(key) -> tuple:
    return (key,) if isinstance(key, str) else tuple(key)


def _show(key) -> str:
    key = _as_tuple(key)
    return repr(key[0]) if len(key) == 1 else repr(key)


def _equal(a, b) -> bool:
    if isinstance(a, Tensor) and isinstance(b, Tensor):
        return a.shape == b.shape and a.dtype == b.dtype and torch.equal(a, b)
    return a == b


def _reads(loss, batch: TensorDictBase, locs: list, out: TensorDictBase) -> bool | None:
    """Whether changing the entries at ``locs`` changes a ``loss_*`` term (a failure counts as a change);
    None when the entries cannot be changed generically (integers)."""
    changed = batch.clone()
    for loc in locs:
        x = _perturbed(changed.get(loc))
        if x is None:
            return None
        changed.set(loc, x)
    try:
        return not _same_terms(_run(loss, changed), out)
    except Exception:  # noqa: BLE001
        return True


def _rename_critic_output(loss, key) -> bool:
    critic = getattr(loss, "critic_network", None)
    done = False
    if isinstance(critic, nn.Module):
        for m in critic.modules():
            if isinstance(m, TensorDictModuleBase) and key in m.out_keys:
                m.out_keys = [_renamed(k) if k == key else k for k in m.out_keys]
                done = True
    return done


def _isolation(loss, batch: TensorDictBase, fields: dict, notes: list[str]) -> list[str]:
    """Critic gradient isolation on the batch as given, then with the stored advantage (value target)
    carrying gradient from the critic (actor): a loss must treat both as constants."""
    violations = []
    for leaky in (False, True):
        l = copy.deepcopy(loss)
        actor_params, critic_params = _networks(l)
        shared = actor_params.keys() & critic_params.keys()  # a shared trunk: exempt
        if shared and not leaky:
            notes.append(f"critic gradient isolation: {len(shared)} tensors shared by actor and critic are exempt")
        actor_only = [v for k, v in actor_params.items() if k not in shared]
        critic_only = [v for k, v in critic_params.items() if k not in shared]
        td = batch.clone()
        if leaky:
            # same values, gradient attached: x + (f − f.detach()), f the sum of the other network's parameters
            carried = []
            for field, params in (("advantage", critic_only), ("value_target", actor_only)):
                key = fields.get(field)
                if isinstance(key, (str, tuple)) and params and td.get(key, None) is not None:
                    f = sum(p.sum() for _, p in params)
                    td.set(key, td.get(key) + (f - f.detach()))
                    carried.append(field)
            if not carried:
                break
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(0)
                out = l(td)
        except Exception as e:
            if not leaky:
                raise
            notes.append(f"inputs treated as constants: the loss refused inputs that carry gradient "
                         f"({type(e).__name__}); fine")
            break
        for name, term in _loss_terms(out).items():
            critic_term = name in _CRITIC_TERMS
            leaked = _leaked(term, actor_only if critic_term else critic_only)
            if not leaked:
                continue
            to = f"the {'actor' if critic_term else 'critic'}'s {leaked[0]}" + (
                f" (+{len(leaked) - 1} more)" if len(leaked) > 1 else "")
            if leaky:
                through = "value_target" if critic_term else "advantage"
                violations.append(f"inputs treated as constants: with a {through} that carries gradient, {name} "
                                  f"sends gradient to {to} (the loss does not detach {through})")
            else:
                violations.append(f"critic gradient isolation: {name} sends gradient to {to}")
    return violations


def _mis_shapes(batch: TensorDictBase, fields: dict):
    """``(field, description, make)`` for each mis-shaped variant of an entry present in the batch."""
    B = list(batch.batch_size)

    def shape(x):
        return list(x.shape)

    def widen(x):  # [*B, k] or [*B] -> [*B, 2]
        x = x.reshape(*B, -1)[..., :1]
        return torch.cat([x, x], -1)

    cases = []
    if batch.get(fields.get("action", "action"), None) is not None:
        cases.append(("action", "with an extra trailing dim ({got} instead of {want})", lambda x: x.unsqueeze(-1)))
    if "sample_log_prob" in fields:
        cases.append(("sample_log_prob", "of shape {got} (instead of {want})", widen))
    for field in ("advantage", "value_target"):
        cases.append((field, "of shape {got} (instead of {want})", lambda x: x.reshape(*B)))
        cases.append((field, "of shape {got} (instead of {want})", widen))
    for field, text, make in cases:
        key = fields.get(field)
        if not isinstance(key, (str, tuple)):
            continue
        x = batch.get(key, None)
        if x is None:
            continue
        try:
            y = make(x)
        except Exception:  # noqa: BLE001 - e.g. an advantage that is already [N]
            continue
        if y.shape == x.shape:
            continue
        yield field, text.format(got=shape(y), want=shape(x)), (lambda _, y=y: y)
