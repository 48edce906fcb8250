"""Diffusion Policy (Chi et al. 2023, "Diffusion Policy: Visuomotor Policy Learning via Action Diffusion"),
on the stroke policies' inputs, in plain PyTorch, with its schedulers written here.

- The 1-D conditional U-Net of the paper (CNN-based variant): residual blocks of two Conv1d (kernel 5)
  + GroupNorm (8) + Mish, each conditioned by FiLM (a per-channel scale and bias from the diffusion
  step's sinusoidal embedding and the observation), down dims (256, 512, 1024) in the literature
  (halving the horizon between levels), a middle of two blocks, and the mirror path up with skip
  connections; the observation is a global condition (not inpainted).
- DDPM (Ho et al. 2020) with 100 training steps and the squared-cosine schedule (Nichol & Dhariwal
  2021: alpha_bar(t) = cos^2(((t / T + s) / (1 + s)) pi / 2), s = 0.008, beta <= 0.999), epsilon
  prediction, the predicted clean sample clipped to [-1, 1] (actions are min-max scaled to it).
- DDIM (Song et al. 2021) on a subset of the training steps at inference: 10 steps, eta = 0 (the paper's
  sampler). With eta = 1 on every training step DDIM is DDPM's ancestral sampler: a test holds them to
  the same sample for the same noise.
- An EMA copy of the weights for evaluation (the paper's power schedule: decay = 1 - (1 + step)^-0.75,
  at most 0.9999).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from spikepingpong.control.chunk import CHUNK_ROWS
from spikepingpong.perception.ema import HISTORY


@dataclass(frozen=True)
class DpConfig:
    k: int = HISTORY
    rows: int = CHUNK_ROWS
    down: tuple[int, ...] = (32, 64, 128)  # the literature's (256, 512, 1024), reduced: see the model card
    kernel: int = 5
    groups: int = 8
    step_embed: int = 64
    obs_embed: int = 64  # the observation's features before they condition the U-Net
    train_steps: int = 100
    infer_steps: int = 10
    vision: bool = False
    image_size: tuple[int, int] = (160, 120)
    predictor: str = "system1"

    def __post_init__(self) -> None:
        object.__setattr__(self, "down", tuple(int(v) for v in self.down))
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))
        if any(d % self.groups for d in self.down):
            raise ValueError(f"down dims {self.down}: each must be a multiple of groups {self.groups}")
        if self.rows % 2 ** (len(self.down) - 1):
            raise ValueError(f"rows {self.rows}: must be a multiple of {2 ** (len(self.down) - 1)} for "
                             f"{len(self.down)} U-Net levels")
        if self.step_embed < 4 or self.step_embed % 2:
            raise ValueError(f"step_embed: expected an even size >= 4, got {self.step_embed}")
        if not 1 <= self.infer_steps <= self.train_steps:
            raise ValueError(f"infer_steps: expected 1..{self.train_steps}, got {self.infer_steps}")


LITERATURE = {"down": (256, 512, 1024), "step_embed": 256, "obs_embed": 256}


# -- schedulers -----------------------------------------------------------------------------------------
def squared_cosine_alpha_bar(steps: int, s: float = 0.008, max_beta: float = 0.999) -> np.ndarray:
    """alpha_bar_t (steps,) of the squared-cosine schedule, from its betas (each at most max_beta)."""
    f = [math.cos(((i / steps) + s) / (1 + s) * math.pi / 2) ** 2 for i in range(steps + 1)]
    betas = np.array([min(1 - f[i + 1] / f[i], max_beta) for i in range(steps)])
    return np.cumprod(1.0 - betas)


def add_noise(x0: torch.Tensor, eps: torch.Tensor, t: torch.Tensor, alpha_bar: torch.Tensor) -> torch.Tensor:
    """x_t = sqrt(ab_t) x0 + sqrt(1 - ab_t) eps (the forward process)."""
    a = alpha_bar[t].reshape(-1, *([1] * (x0.dim() - 1)))
    return a.sqrt() * x0 + (1 - a).sqrt() * eps


def ddim_step(x: torch.Tensor, eps: torch.Tensor, ab_t: float, ab_prev: float, eta: float,
              noise: torch.Tensor | None) -> torch.Tensor:
    """One DDIM step t -> prev (Song et al. 2021, eq. 12), the clean estimate clipped to [-1, 1]."""
    x0 = ((x - math.sqrt(1 - ab_t) * eps) / math.sqrt(ab_t)).clamp(-1, 1)
    eps = (x - math.sqrt(ab_t) * x0) / math.sqrt(1 - ab_t)  # the noise consistent with the clipped estimate
    sigma = eta * math.sqrt((1 - ab_prev) / (1 - ab_t) * (1 - ab_t / ab_prev))
    out = math.sqrt(ab_prev) * x0 + math.sqrt(max(1 - ab_prev - sigma**2, 0.0)) * eps
    if sigma > 0 and noise is not None:
        out = out + sigma * noise
    return out


def ddpm_step(x: torch.Tensor, eps: torch.Tensor, ab_t: float, ab_prev: float, noise: torch.Tensor | None
              ) -> torch.Tensor:
    """One ancestral DDPM step t -> t-1 (Ho et al. 2020): the posterior mean from the clipped clean
    estimate, plus the posterior standard deviation (beta tilde) times noise."""
    beta = 1 - ab_t / ab_prev
    x0 = ((x - math.sqrt(1 - ab_t) * eps) / math.sqrt(ab_t)).clamp(-1, 1)
    mean = (math.sqrt(ab_prev) * beta / (1 - ab_t)) * x0 + (math.sqrt(1 - beta) * (1 - ab_prev) / (1 - ab_t)) * x
    if noise is not None and ab_prev < 1.0:
        mean = mean + math.sqrt(beta * (1 - ab_prev) / (1 - ab_t)) * noise
    return mean


def timesteps(train_steps: int, infer_steps: int) -> list[int]:
    """The training steps DDIM visits, descending (evenly spaced, as the usual 'leading' spacing)."""
    ratio = train_steps // infer_steps
    return [i * ratio for i in range(infer_steps)][::-1]


def sample(model, cond: torch.Tensor, x: torch.Tensor, alpha_bar: np.ndarray, steps: list[int], eta: float = 0.0,
           noises: list[torch.Tensor] | None = None, ddpm: bool = False) -> torch.Tensor:
    """Denoise x (B, rows, 6) from pure noise over `steps` (descending training steps). noises: one per
    step for eta > 0 or DDPM (the last step adds none)."""
    for i, t in enumerate(steps):
        prev = steps[i + 1] if i + 1 < len(steps) else -1
        ab_t, ab_prev = float(alpha_bar[t]), float(alpha_bar[prev]) if prev >= 0 else 1.0
        eps = model(x, torch.full((x.shape[0],), t, dtype=torch.long, device=x.device), cond)
        z = None if noises is None or prev < 0 else noises[i]
        x = ddpm_step(x, eps, ab_t, ab_prev, z) if ddpm else ddim_step(x, eps, ab_t, ab_prev, eta, z)
    return x


# -- the network --------------------------------------------------------------------------------------
class StepEmbedding(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, dim))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        f = torch.exp(torch.arange(half, dtype=torch.float32, device=t.device) * (-math.log(10000.0) / (half - 1)))
        a = t.float()[:, None] * f[None]
        return self.mlp(torch.cat([a.sin(), a.cos()], -1))


class ConvBlock(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int):
        super().__init__(nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish())


class ResBlock(nn.Module):
    """Two ConvBlocks, FiLM between them (scale and bias per channel from the condition), a residual."""

    def __init__(self, c_in: int, c_out: int, cond: int, kernel: int, groups: int):
        super().__init__()
        self.a, self.b = ConvBlock(c_in, c_out, kernel, groups), ConvBlock(c_out, c_out, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(c)[..., None].chunk(2, dim=1)
        return self.b(scale * self.a(x) + bias) + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """eps (B, rows, 6) from x_t (B, rows, 6), the step t (B,) and the observation condition (B, obs)."""

    def __init__(self, cfg: DpConfig, obs_dim: int):
        super().__init__()
        self.step = StepEmbedding(cfg.step_embed)
        cond = cfg.step_embed + obs_dim
        dims = [6, *cfg.down]
        pairs = list(zip(dims[:-1], dims[1:], strict=True))
        k, g = cfg.kernel, cfg.groups
        self.downs = nn.ModuleList()
        for i, (a, b) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.downs.append(nn.ModuleList([ResBlock(a, b, cond, k, g), ResBlock(b, b, cond, k, g),
                                             nn.Identity() if last else nn.Conv1d(b, b, 3, stride=2, padding=1)]))
        mid = cfg.down[-1]
        self.mids = nn.ModuleList([ResBlock(mid, mid, cond, k, g), ResBlock(mid, mid, cond, k, g)])
        self.ups = nn.ModuleList()
        for a, b in reversed(pairs[1:]):  # every level up doubles the horizon back (the top skip is not used)
            self.ups.append(nn.ModuleList([ResBlock(2 * b, a, cond, k, g), ResBlock(a, a, cond, k, g),
                                           nn.ConvTranspose1d(a, a, 4, stride=2, padding=1)]))
        self.final = nn.Sequential(ConvBlock(cfg.down[0], cfg.down[0], k, g), nn.Conv1d(cfg.down[0], 6, 1))

    def forward(self, x: torch.Tensor, t: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        c = torch.cat([self.step(t), obs], -1)
        h = x.transpose(1, 2)
        skips = []
        for r1, r2, down in self.downs:
            h = r2(r1(h, c), c)
            skips.append(h)
            h = down(h)
        for r in self.mids:
            h = r(h, c)
        for r1, r2, up in self.ups:
            h = r2(r1(torch.cat([h, skips.pop()], 1), c), c)
            h = up(h)
        return self.final(h).transpose(1, 2)


class DpNet(nn.Module):
    """The observation encoder and the U-Net. obs(xp, xv, m, xq, xg, image) -> (B, obs_embed [+ image])."""

    def __init__(self, cfg: DpConfig):
        super().__init__()
        self.cfg = cfg
        n_obs = cfg.k * 7 + 6 + 4
        self.obs_mlp = nn.Sequential(nn.Linear(n_obs, 2 * cfg.obs_embed), nn.Mish(),
                                     nn.Linear(2 * cfg.obs_embed, cfg.obs_embed))
        obs_dim = cfg.obs_embed
        if cfg.vision:
            from spikepingpong.models.vision import ImageEncoder, SpatialSoftmax

            self.backbone = ImageEncoder()
            self.keypoints = SpatialSoftmax()
            self.image_proj = nn.Linear(2 * self.backbone.channels, cfg.obs_embed)
            obs_dim += cfg.obs_embed
        self.unet = ConditionalUnet1D(cfg, obs_dim)

    def obs(self, xp, xv, m, xq, xg, image=None) -> torch.Tensor:
        b = xq.shape[0]
        flat = torch.cat([torch.cat([xp, xv, m[..., None]], -1).reshape(b, -1), xq, xg], -1)
        o = self.obs_mlp(flat)
        if self.cfg.vision:
            o = torch.cat([o, self.image_proj(self.keypoints(self.backbone(image)))], -1)
        return o

    def forward(self, x, t, obs):
        return self.unet(x, t, obs)


def ema_decay(step: int, power: float = 0.75, max_decay: float = 0.9999) -> float:
    """The EMA's decay at an optimiser step (Diffusion Policy's EMAModel: inv_gamma 1, power 0.75)."""
    return float(min(max(1 - (1 + step) ** -power, 0.0), max_decay))
