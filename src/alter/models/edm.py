"""EDM (Karras et al. 2022) as the paper uses it: one function per equation.

Notation: x is a clean action chunk (z-scored, so sigma_data = 1), sigma the noise level,
D(x; sigma) the denoiser, F the raw network. Every function takes sigma as a tensor that broadcasts
against x (a per-sample vector is reshaped with `_per_sample`).

Paper, Sec. III: the denoising loss (eq. denoising-loss) with weight w(sigma) = lambda(sigma), the
probability-flow ODE dx/dsigma = -sigma * s(x, sigma) = (x - D(x; sigma)) / sigma solved by
Algorithm 1 of Karras et al. (Heun, Euler on the last step to sigma = 0); the authors' release used
plain Euler, available here as a switch.
"""

from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn

SIGMA_DATA = 1.0
SIGMA_MIN = 0.001
SIGMA_MAX = 50.0
RHO = 7.0
P_MEAN = -1.2
P_STD = 1.2

DenoiseFn = Callable[[Tensor, Tensor], Tensor]
"""D(x, sigma) -> denoised x; sigma has shape (B,) for a batch x of shape (B, ...)."""


def _per_sample(sigma: Tensor, x: Tensor) -> Tensor:
    """Reshape a per-sample sigma of shape (B,) to (B, 1, ..., 1) so it broadcasts against x."""
    return sigma.reshape(sigma.shape + (1,) * (x.dim() - sigma.dim()))


# --- Preconditioning (Karras et al. 2022, Table 1, "EDM" column) -------------------------------


def c_skip(sigma: Tensor, sigma_data: float = SIGMA_DATA) -> Tensor:
    """c_skip(sigma) = sigma_data^2 / (sigma^2 + sigma_data^2)."""
    return sigma_data**2 / (sigma**2 + sigma_data**2)


def c_out(sigma: Tensor, sigma_data: float = SIGMA_DATA) -> Tensor:
    """c_out(sigma) = sigma * sigma_data / sqrt(sigma^2 + sigma_data^2)."""
    return sigma * sigma_data / (sigma**2 + sigma_data**2).sqrt()


def c_in(sigma: Tensor, sigma_data: float = SIGMA_DATA) -> Tensor:
    """c_in(sigma) = 1 / sqrt(sigma^2 + sigma_data^2)."""
    return 1.0 / (sigma**2 + sigma_data**2).sqrt()


def c_noise(sigma: Tensor) -> Tensor:
    """c_noise(sigma) = ln(sigma) / 4."""
    return sigma.log() / 4.0


def loss_weight(sigma: Tensor, sigma_data: float = SIGMA_DATA) -> Tensor:
    """lambda(sigma) = (sigma^2 + sigma_data^2) / (sigma * sigma_data)^2  (so lambda * c_out^2 = 1)."""
    return (sigma**2 + sigma_data**2) / (sigma * sigma_data) ** 2


def sample_training_sigma(
    n: int, generator: torch.Generator | None = None, p_mean: float = P_MEAN, p_std: float = P_STD
) -> Tensor:
    """ln(sigma) ~ N(P_mean, P_std^2): sigma = exp(P_mean + P_std * n),  n ~ N(0, 1)."""
    return (p_mean + p_std * torch.randn(n, generator=generator)).exp()


# --- The denoiser D and its loss ---------------------------------------------------------------


class Denoiser(nn.Module):
    """D(x, sigma, cond) = c_skip(sigma) x + c_out(sigma) F(c_in(sigma) x, c_noise(sigma), cond).

    `network(x_in, c_noise, cond)` is the raw F; `cond` is whatever the network consumes (for the
    DiT, the encoded observation context). sigma has shape (B,).
    """

    def __init__(self, network: nn.Module, sigma_data: float = SIGMA_DATA):
        super().__init__()
        self.network = network
        self.sigma_data = sigma_data

    def forward(self, x: Tensor, sigma: Tensor, cond: object) -> Tensor:
        s = _per_sample(sigma, x)
        raw = self.network(c_in(s, self.sigma_data) * x, c_noise(sigma), cond)
        return c_skip(s, self.sigma_data) * x + c_out(s, self.sigma_data) * raw


def denoising_errors(denoise: DenoiseFn, x: Tensor, sigma: Tensor, noise: Tensor) -> Tensor:
    """lambda(sigma) (D(x + sigma n, sigma) - x)^2 per element, shaped like x."""
    s = _per_sample(sigma, x)
    error = (denoise(x + s * noise, sigma) - x) ** 2
    return loss_weight(s) * error


def denoising_loss(denoise: DenoiseFn, x: Tensor, sigma: Tensor, noise: Tensor) -> Tensor:
    """L = E[ lambda(sigma) || D(x + sigma n, sigma) - x ||^2 ]  (mean over batch and elements)."""
    return denoising_errors(denoise, x, sigma, noise).mean()


def guided(d_cond: Tensor, d_uncond: Tensor, weight: float) -> Tensor:
    """Classifier-free guidance: D_w = D_uncond + w (D_cond - D_uncond)  (w = 1: no guidance)."""
    return d_uncond + weight * (d_cond - d_uncond)


# --- Sampling: time steps and ODE solvers ------------------------------------------------------


def karras_sigmas(
    n_steps: int, sigma_min: float = SIGMA_MIN, sigma_max: float = SIGMA_MAX, rho: float = RHO
) -> Tensor:
    """t_i = (s_max^(1/rho) + i/(N-1) (s_min^(1/rho) - s_max^(1/rho)))^rho for i < N, and t_N = 0.

    Returns N + 1 noise levels in float64, from sigma_max down to 0.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    i = torch.arange(n_steps, dtype=torch.float64)
    ramp = i / max(n_steps - 1, 1)
    inv_rho = 1.0 / rho
    sigmas = (sigma_max**inv_rho + ramp * (sigma_min**inv_rho - sigma_max**inv_rho)) ** rho
    return torch.cat([sigmas, torch.zeros(1, dtype=torch.float64)])


def _ode_slope(denoise: DenoiseFn, x: Tensor, sigma: float) -> Tensor:
    """dx/dsigma = (x - D(x; sigma)) / sigma  (probability-flow ODE, paper eq. pf-ode)."""
    sigma_batch = torch.full((x.shape[0],), sigma, dtype=x.dtype, device=x.device)
    return (x - denoise(x, sigma_batch)) / sigma


def sample_euler(denoise: DenoiseFn, x: Tensor, sigmas: Tensor) -> Tensor:
    """x_{i+1} = x_i + (t_{i+1} - t_i) d_i,  d_i = (x_i - D(x_i; t_i)) / t_i.  N denoiser calls."""
    for t_cur, t_next in zip(sigmas[:-1].tolist(), sigmas[1:].tolist(), strict=True):
        x = x + (t_next - t_cur) * _ode_slope(denoise, x, t_cur)
    return x


def sample_heun(denoise: DenoiseFn, x: Tensor, sigmas: Tensor) -> Tensor:
    """Karras et al. Algorithm 1: Heun's 2nd-order step, Euler on the last step to t_N = 0.

    x_{i+1} = x_i + (t_{i+1} - t_i) (d_i + d'_i) / 2,  d'_i = (x'_{i+1} - D(x'_{i+1}; t_{i+1})) / t_{i+1}.
    2N - 1 denoiser calls.
    """
    for t_cur, t_next in zip(sigmas[:-1].tolist(), sigmas[1:].tolist(), strict=True):
        slope = _ode_slope(denoise, x, t_cur)
        x_euler = x + (t_next - t_cur) * slope
        if t_next == 0:
            x = x_euler
        else:
            x = x + (t_next - t_cur) * 0.5 * (slope + _ode_slope(denoise, x_euler, t_next))
    return x


SAMPLERS = {"heun": sample_heun, "euler": sample_euler}


def denoiser_calls(sampler: str, n_steps: int) -> int:
    """Network evaluations per chunk: Euler N, Heun 2N - 1 (no second call on the last step)."""
    return n_steps if sampler == "euler" else 2 * n_steps - 1


def sample(
    denoise: DenoiseFn,
    shape: tuple[int, ...],
    n_steps: int,
    sampler: str = "heun",
    generator: torch.Generator | None = None,
    sigma_min: float = SIGMA_MIN,
    sigma_max: float = SIGMA_MAX,
    rho: float = RHO,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
    noise_scale: float = 1.0,
    row_generators: Sequence[tuple[torch.Generator | None, int]] | None = None,
) -> Tensor:
    """Draw x_0 ~ N(0, (noise_scale sigma_max)^2 I) and integrate the ODE to sigma = 0 with the named solver.

    `row_generators` [(generator, n), ...] (n summing to shape[0]) draws each group of n consecutive
    rows from its own generator, exactly the noise `sample` with shape (n, ...) and that generator
    would draw: batching several episodes' calls then leaves each episode's noise unchanged.

    noise_scale = 1 is the exact sampler; below 1 it draws the start closer to the origin, which at
    sigma_max (where D is the conditional mean) moves samples towards the conditional mean chunk
    (a "temperature"; 0 gives one deterministic chunk per observation).

    The noise is drawn on the CPU from `generator` and then moved, so a seed gives the same chunk on
    every device.
    """
    if sampler not in SAMPLERS:
        raise ValueError(f"unknown sampler {sampler!r}; allowed: {', '.join(SAMPLERS)}")
    sigmas = karras_sigmas(n_steps, sigma_min, sigma_max, rho)
    if row_generators is None:
        row_generators = [(generator, shape[0])]
    if sum(n for _, n in row_generators) != shape[0]:
        raise ValueError(f"row_generators cover {sum(n for _, n in row_generators)} rows, not {shape[0]}")
    draws = [torch.randn((n, *shape[1:]), generator=g, dtype=dtype) for g, n in row_generators]
    x = ((draws[0] if len(draws) == 1 else torch.cat(draws)) * (noise_scale * sigmas[0].item())).to(device)
    return SAMPLERS[sampler](denoise, x, sigmas)
