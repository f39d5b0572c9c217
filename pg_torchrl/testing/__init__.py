"""Test tools (``pg_torchrl.testing``) for policy-gradient losses and estimators: an MDP whose J(θ) and ∇J are exact, a statistical
test that a loss's gradient is unbiased for ∇J, and a contract check of a ``LossModule``.

Key equations (numbered as referenced below):

    (1) J(θ) = E[Σ_{t<H} γᵗ r(sₜ, aₜ)],  s₀ ~ ρ, aₜ ~ πθ(·|sₜ), sₜ₊₁ ~ P(·|sₜ, aₜ)     every episode lasts H steps
    (2) d₀ = ρ,  dₜ₊₁(s') = Σ_{s,a} dₜ(s) πθ(a|s) P(s'|s, a)                        state distribution at step t
    (3) J(θ) = Σ_{t<H} γᵗ Σ_{s,a} dₜ(s) πθ(a|s) r(s, a)                              exact, differentiable in θ
    (4) ĝ = −H ∇θ L(θ)     the ∇J estimate of a loss L that is a mean over the E·H transitions of E episodes
    (5) tᵢ = (ḡᵢ − ∇Jᵢ) / (sᵢ / √B),  ḡ, s the mean and std of ĝ over B independent batches;
        reject when minᵢ pᵢ < α / P  (two-sided Student-t p-values, B − 1 dof; Bonferroni over P coordinates)

Only torch, tensordict and torchrl are imported: the tools serve any TorchRL loss, ours or not.
See docs/testing.md for what each check proves and the measured power and false-alarm rate of (5).
"""
from pg_torchrl.testing.contract import check_loss_contract
from pg_torchrl.testing.gradient import GradientComparison, assert_unbiased_gradient, t_test_p_value
from pg_torchrl.testing.mdp import TabularMDP

__all__ = ["TabularMDP", "GradientComparison", "assert_unbiased_gradient", "check_loss_contract", "t_test_p_value"]
