"""The trust-region machinery: Fisher-vector products, conjugate gradient, the backtracking step."""
import pytest
import torch
from torch import nn

from pg_torchrl.optim import conjugate_gradient, fisher_vector_product, flat_grad, trust_region_step


class TinyPolicy(nn.Module):
    """Categorical policy, logits = W s + b, on a fixed batch of states; π_old frozen at construction."""

    def __init__(self, seed=0, n_states=16, obs_dim=3, n_actions=4):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.lin = nn.Linear(obs_dim, n_actions).double()
        with torch.no_grad():
            for p in self.lin.parameters():
                p.copy_(torch.randn(p.shape, generator=g, dtype=torch.float64))
        self.obs = torch.randn(n_states, obs_dim, generator=g, dtype=torch.float64)
        self.actions = torch.randint(n_actions, (n_states,), generator=g)
        self.adv = torch.randn(n_states, generator=g, dtype=torch.float64)
        with torch.no_grad():
            self.old_logp = self.lin(self.obs).log_softmax(-1)

    def params(self):
        return list(self.parameters())

    def kl(self):
        """D̄_KL(π_old ‖ πθ) = mean_s Σ_a π_old (log π_old − log πθ)."""
        logp = self.lin(self.obs).log_softmax(-1)
        return (self.old_logp.exp() * (self.old_logp - logp)).sum(-1).mean()

    def loss(self):
        """−L(θ) = −mean πθ(a|s)/π_old(a|s) · A."""
        logp = self.lin(self.obs).log_softmax(-1).gather(-1, self.actions[:, None]).squeeze(-1)
        old = self.old_logp.gather(-1, self.actions[:, None]).squeeze(-1)
        return -((logp - old).exp() * self.adv).mean()


def explicit_fisher(pol: TinyPolicy) -> torch.Tensor:
    """∇²_θ D̄_KL by torch.autograd.functional.hessian over the flat parameter vector."""
    shapes = [p.shape for p in pol.params()]
    flat0 = torch.cat([p.detach().reshape(-1) for p in pol.params()])

    def kl_of(flat):
        w, b = flat[: shapes[0].numel()].view(shapes[0]), flat[shapes[0].numel():].view(shapes[1])
        logp = (pol.obs @ w.T + b).log_softmax(-1)
        return (pol.old_logp.exp() * (pol.old_logp - logp)).sum(-1).mean()

    return torch.autograd.functional.hessian(kl_of, flat0)


def test_kl_is_zero_with_zero_gradient_at_theta_old():
    pol = TinyPolicy()
    assert abs(pol.kl().item()) < 1e-12
    assert flat_grad(pol.kl(), pol.params()).abs().max() < 1e-12


@pytest.mark.parametrize("damping", [0.0, 0.1])
def test_fisher_vector_product_matches_the_explicit_hessian(damping):
    pol = TinyPolicy()
    F = explicit_fisher(pol)
    n = F.shape[0]
    for seed in range(3):
        v = torch.randn(n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
        torch.testing.assert_close(fisher_vector_product(pol.kl, pol.params(), v, damping=damping),
                                   F @ v + damping * v, rtol=1e-8, atol=1e-10)


def test_conjugate_gradient_solves_spd_systems():
    g = torch.Generator().manual_seed(0)
    for n in (3, 10, 40):
        M = torch.randn(n, n, generator=g, dtype=torch.float64)
        A = M @ M.T + 0.1 * torch.eye(n, dtype=torch.float64)
        b = torch.randn(n, generator=g, dtype=torch.float64)
        out = conjugate_gradient(lambda v: A @ v, b, iterations=10 * n, residual_tol=1e-20)
        torch.testing.assert_close(out.x, torch.linalg.solve(A, b), rtol=1e-6, atol=1e-8)
        assert out.residual < 1e-12


def test_conjugate_gradient_on_the_damped_fisher_of_a_policy():
    pol = TinyPolicy(seed=2)
    F = explicit_fisher(pol) + 0.1 * torch.eye(sum(p.numel() for p in pol.params()), dtype=torch.float64)
    b = -flat_grad(pol.loss(), pol.params())
    out = conjugate_gradient(lambda v: fisher_vector_product(pol.kl, pol.params(), v, damping=0.1), b,
                             iterations=100, residual_tol=1e-24)
    torch.testing.assert_close(out.x, torch.linalg.solve(F, b), rtol=1e-6, atol=1e-9)
    # the reference budget (10 iterations) already gets most of the way
    ten = conjugate_gradient(lambda v: fisher_vector_product(pol.kl, pol.params(), v, damping=0.1), b, iterations=10)
    assert ten.iterations <= 10 and ten.residual < 1e-6 * (b @ b).item()


def test_accepted_step_satisfies_the_constraint_and_improves():
    for seed in range(5):
        pol = TinyPolicy(seed=seed)
        before = [p.detach().clone() for p in pol.params()]
        loss0 = pol.loss().item()
        res = trust_region_step(pol.params(), pol.loss, pol.kl, max_kl=0.01)
        assert res.accepted
        with torch.no_grad():
            assert pol.kl().item() <= 0.01 and abs(pol.kl().item() - res.kl) < 1e-12
            assert loss0 - pol.loss().item() == pytest.approx(res.improvement) and res.improvement > 0
        assert any(not torch.equal(a, b) for a, b in zip(before, pol.params()))
        assert res.step_fraction == pytest.approx(0.8 ** res.backtracks)
        assert res.improvement_ratio > 0


def test_failed_line_search_restores_every_parameter_bit_identically():
    pol = TinyPolicy(seed=1)
    before = [p.detach().clone() for p in pol.params()]
    # the constraint can never be met: every candidate is rejected
    res = trust_region_step(pol.params(), pol.loss, lambda: pol.kl() + 1.0, fisher_kl_fn=pol.kl, max_kl=0.01)
    assert not res.accepted and res.backtracks == 10 and res.step_fraction == 0.0
    assert all(torch.equal(a, b) for a, b in zip(before, pol.params()))


def test_natural_gradient_step_lands_on_the_quadratic_boundary():
    """NPG (no line search, no damping): ½ ΔᵀFΔ = δ for the step taken, and Δ ∝ F⁻¹∇L."""
    pol = TinyPolicy(seed=3)
    F = explicit_fisher(pol)
    theta0 = torch.cat([p.detach().reshape(-1) for p in pol.params()])
    g = -flat_grad(pol.loss(), pol.params())
    res = trust_region_step(pol.params(), pol.loss, pol.kl, max_kl=0.01, line_search=False, damping=0.0,
                            cg_iterations=200, cg_residual_tol=1e-30)
    delta = torch.cat([p.detach().reshape(-1) for p in pol.params()]) - theta0
    assert res.accepted and res.backtracks == 0
    assert 0.5 * (delta @ F @ delta).item() == pytest.approx(0.01, rel=1e-6)
    # F Δ ∝ ∇L: the step is the natural gradient (F is singular — a shift of all logits — so compare F Δ)
    F_delta = F @ delta
    cos = (F_delta @ g) / (F_delta.norm() * g.norm())
    assert cos.item() == pytest.approx(1.0, abs=1e-6)
