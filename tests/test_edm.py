"""EDM identities, the time-step schedule and both ODE samplers on a known Gaussian mixture."""

import math

import pytest
import torch

from alter.models import edm

SIGMAS = torch.logspace(-3, math.log10(50), 200, dtype=torch.float64)


def test_loss_weight_times_c_out_squared_is_one():
    for sigma_data in (0.5, 1.0):
        product = edm.loss_weight(SIGMAS, sigma_data) * edm.c_out(SIGMAS, sigma_data) ** 2
        torch.testing.assert_close(product, torch.ones_like(SIGMAS), rtol=1e-12, atol=0)


def test_preconditioning_identities():
    tiny, huge = torch.tensor(1e-8, dtype=torch.float64), torch.tensor(1e8, dtype=torch.float64)
    assert edm.c_skip(tiny).item() == pytest.approx(1.0)  # D -> x at sigma -> 0
    assert edm.c_out(tiny).item() == pytest.approx(0.0, abs=1e-7)
    assert edm.c_skip(huge).item() == pytest.approx(0.0, abs=1e-12)  # D -> F at sigma -> inf
    assert edm.c_out(huge).item() == pytest.approx(1.0)
    # unit variance of the network input: c_in^2 (sigma_data^2 + sigma^2) = 1
    torch.testing.assert_close(edm.c_in(SIGMAS) ** 2 * (1 + SIGMAS**2), torch.ones_like(SIGMAS))
    # c_skip + c_out^2 / sigma_data^2 = 1 (here sigma_data = 1)
    torch.testing.assert_close(edm.c_skip(SIGMAS) + edm.c_out(SIGMAS) ** 2, torch.ones_like(SIGMAS))
    assert edm.c_noise(torch.tensor(math.e**4)).item() == pytest.approx(1.0)
    assert edm.loss_weight(torch.tensor(1.0)).item() == pytest.approx(2.0)


def test_training_sigma_is_log_normal():
    generator = torch.Generator().manual_seed(0)
    log_sigma = edm.sample_training_sigma(200_000, generator).log()
    assert log_sigma.mean().item() == pytest.approx(-1.2, abs=0.01)
    assert log_sigma.std().item() == pytest.approx(1.2, abs=0.01)


def test_karras_schedule_endpoints_and_rho():
    sigmas = edm.karras_sigmas(50)
    assert sigmas.shape == (51,)
    assert sigmas[0].item() == pytest.approx(50.0)
    assert sigmas[49].item() == pytest.approx(0.001)
    assert sigmas[50].item() == 0.0
    assert torch.all(sigmas[1:] < sigmas[:-1])
    # sigma^(1/rho) is linear in the step index
    root = sigmas[:50] ** (1 / 7)
    torch.testing.assert_close(root.diff(), torch.full((49,), root.diff()[0].item(), dtype=torch.float64))
    assert edm.denoiser_calls("heun", 50) == 99 and edm.denoiser_calls("euler", 50) == 50


class GaussianMixture:
    """p(x) = sum_k w_k N(mu_k, s_k^2) in 1-D, with its exact denoiser E[x | x + sigma n]."""

    weights = torch.tensor([0.3, 0.7], dtype=torch.float64)
    means = torch.tensor([-2.0, 1.5], dtype=torch.float64)
    stds = torch.tensor([0.3, 0.5], dtype=torch.float64)

    def mean(self) -> float:
        return float((self.weights * self.means).sum())

    def variance(self) -> float:
        second = (self.weights * (self.stds**2 + self.means**2)).sum()
        return float(second - self.mean() ** 2)

    def denoise(self, x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """D*(x; sigma) = sum_k r_k(x) [mu_k + s_k^2 / (s_k^2 + sigma^2) (x - mu_k)]."""
        var = self.stds**2 + sigma.reshape(-1, 1, 1) ** 2  # (B, 1, K)
        log_r = self.weights.log() - 0.5 * (x.unsqueeze(-1) - self.means) ** 2 / var - 0.5 * var.log()
        r = torch.softmax(log_r, dim=-1)
        posterior = self.means + self.stds**2 / var * (x.unsqueeze(-1) - self.means)
        return (r * posterior).sum(-1)


@pytest.mark.parametrize(
    ("sampler", "steps", "var_rel"),
    # first-order Euler needs more steps for the same accuracy as Heun (measured: var -4.6 % at 50)
    [("heun", 50, 0.02), ("heun", 18, 0.05), ("euler", 50, 0.06), ("euler", 200, 0.02)],
)
def test_samplers_recover_a_gaussian_mixture(sampler, steps, var_rel):
    mixture = GaussianMixture()
    generator = torch.Generator().manual_seed(1)
    x = edm.sample(mixture.denoise, (20_000, 1), steps, sampler, generator, dtype=torch.float64)
    x = x.squeeze(1)
    assert x.mean().item() == pytest.approx(mixture.mean(), abs=0.04)
    assert x.var().item() == pytest.approx(mixture.variance(), rel=var_rel)
    assert (x < -0.5).double().mean().item() == pytest.approx(0.3, abs=0.01)
    left = x[x < -0.5]
    assert left.std().item() == pytest.approx(0.3, rel=0.1)


def test_noise_scale_zero_gives_one_chunk_and_smaller_scales_shrink_the_spread():
    mixture = GaussianMixture()
    draws = {}
    for scale in (1.0, 0.5, 0.0):
        generator = torch.Generator().manual_seed(3)
        x = edm.sample(
            mixture.denoise, (4_000, 1), 18, "heun", generator, dtype=torch.float64, noise_scale=scale
        )
        draws[scale] = x.squeeze(1)
    assert draws[0.0].std().item() < 1e-9  # every start is the origin: one deterministic chunk
    assert draws[0.5].var().item() < 0.8 * draws[1.0].var().item()
    same = torch.Generator().manual_seed(3)
    exact = edm.sample(mixture.denoise, (4_000, 1), 18, "heun", same, dtype=torch.float64)
    assert torch.equal(exact.squeeze(1), draws[1.0])  # 1 is the default, exact sampler


def test_exact_denoiser_has_zero_loss_gradient_direction():
    """The exact posterior mean beats any shifted denoiser in the weighted loss (Tweedie)."""
    mixture = GaussianMixture()
    generator = torch.Generator().manual_seed(2)
    comp = torch.multinomial(mixture.weights, 100_000, replacement=True, generator=generator)
    x = mixture.means[comp] + mixture.stds[comp] * torch.randn(
        100_000, generator=generator, dtype=torch.float64
    )
    x = x.unsqueeze(1)
    sigma = edm.sample_training_sigma(100_000, generator).double()
    noise = torch.randn(x.shape, generator=generator, dtype=torch.float64)
    exact = edm.denoising_loss(mixture.denoise, x, sigma, noise)
    shifted = edm.denoising_loss(
        lambda y, s: mixture.denoise(y, s) + 0.1 * edm.c_out(s).unsqueeze(1), x, sigma, noise
    )
    assert exact < shifted


def test_denoiser_wrapper_applies_preconditioning():
    class Constant(torch.nn.Module):
        def forward(self, x_in, c_noise, cond):
            self.seen = (x_in, c_noise)
            return torch.ones_like(x_in)

    network = Constant()
    denoiser = edm.Denoiser(network)
    x = torch.full((2, 3), 2.0)
    sigma = torch.tensor([0.5, 3.0])
    out = denoiser(x, sigma, None)
    s = sigma.unsqueeze(1)
    torch.testing.assert_close(out, edm.c_skip(s) * x + edm.c_out(s))
    torch.testing.assert_close(network.seen[0], edm.c_in(s) * x)
    torch.testing.assert_close(network.seen[1], sigma.log() / 4)


def test_guidance_weight_one_is_the_conditional_denoiser():
    d_cond, d_uncond = torch.ones(3, 2), -torch.ones(3, 2)
    torch.testing.assert_close(edm.guided(d_cond, d_uncond, 1.0), d_cond)
    torch.testing.assert_close(edm.guided(d_cond, d_uncond, 1.5), torch.full((3, 2), 2.0))
