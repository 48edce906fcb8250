"""ACT (Zhao et al. 2023, "Learning Fine-Grained Bimanual Manipulation with Low-Cost Hardware"), on the
stroke policies' inputs, in plain PyTorch.

The structure follows the original and LeRobot's port of it (facts, not code):
- a conditional VAE. At training time an encoder reads [CLS, joint state, the action chunk's rows]
  (sinusoidal position embedding, `vae_layers` Transformer layers) and its CLS output gives the mean
  and log-variance of a `latent`-d style variable z; at inference z = 0 and the encoder is not used
  (nor shipped);
- the policy's Transformer encoder reads one token each for z, the robot state (the six joints), the
  ball's state (the K filtered positions, velocities and their mask, one token, as ACT gives the
  environment state its own) and the target region (one-hot), plus one token per cell of the image
  feature map (pooled to 5 x 4) when vision is used; learned position embeddings;
- a decoder (one layer: the original's 7-layer decoder only ever used its first output) whose learned
  queries, one per chunk row, cross-attend to the encoder's output, and a linear head to the rows' joint
  targets;
- the loss: L1 on the (standard-scaled) chunk, its padded rows masked, plus `kl_weight` x KL(q(z) || N(0, I)).
Post-norm layers, ReLU, dropout 0.1, as the original.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from spikepingpong.control.chunk import CHUNK_ROWS
from spikepingpong.perception.ema import HISTORY


@dataclass(frozen=True)
class ActConfig:
    k: int = HISTORY
    rows: int = CHUNK_ROWS
    # the literature's ACT: dim 512, 8 heads, 4 encoder layers, feed-forward 3200 (Zhao et al.; LeRobot's
    # defaults); the shipped model is smaller (see LITERATURE and the model card)
    dim: int = 128
    heads: int = 8
    enc_layers: int = 4
    dec_layers: int = 1
    vae_layers: int = 4
    ff: int = 512
    latent: int = 32
    dropout: float = 0.1
    kl_weight: float = 10.0
    vision: bool = False
    image_size: tuple[int, int] = (160, 120)  # (w, h) px, when vision is used
    predictor: str = "system1"  # the filter whose states it was trained on

    def __post_init__(self) -> None:
        for name in ("k", "rows", "dim", "heads", "enc_layers", "dec_layers", "ff", "latent"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if self.dim % self.heads:
            raise ValueError(f"dim {self.dim} is not a multiple of heads {self.heads}")
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))


LITERATURE = {"dim": 512, "heads": 8, "enc_layers": 4, "dec_layers": 1, "vae_layers": 4, "ff": 3200}


def _sinusoid(n: int, d: int) -> torch.Tensor:
    pos = torch.arange(n, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, d, 2, dtype=torch.float32) * (-math.log(10000.0) / d))
    pe = torch.zeros(n, d)
    pe[:, 0::2], pe[:, 1::2] = torch.sin(pos * div), torch.cos(pos * div)
    return pe


class ActNet(nn.Module):
    """Inputs normalised: xp, xv (B, K, 3), m (B, K), xq (B, 6), xg (B, 4), image (B, 3, H, W) or None.
    forward(..., chunk=None) -> (B, rows, 6) standard-scaled joint targets, and (mu, logvar) when a
    chunk is given (training)."""

    def __init__(self, cfg: ActConfig, with_vae: bool = True):
        super().__init__()
        self.cfg = cfg
        d = cfg.dim

        def layer() -> nn.TransformerEncoderLayer:
            return nn.TransformerEncoderLayer(d, cfg.heads, cfg.ff, cfg.dropout, batch_first=True)

        self.ball = nn.Linear(cfg.k * 7, d)
        self.robot = nn.Linear(6, d)
        self.goal = nn.Linear(4, d)
        self.latent_in = nn.Linear(cfg.latent, d)
        n_tokens = 4
        if cfg.vision:
            from spikepingpong.models.vision import ImageEncoder, image_size_after

            self.backbone = ImageEncoder()
            self.image_proj = nn.Conv2d(self.backbone.channels, d, 1)
            w, h = image_size_after(cfg.image_size)
            self.grid = ((h + 1) // 2, (w + 1) // 2)  # the map pooled 2x: 5 x 4 = 20 tokens for 160 x 120
            self.pool = nn.AdaptiveAvgPool2d(self.grid)
            n_tokens += self.grid[0] * self.grid[1]
        self.pos = nn.Parameter(0.02 * torch.randn(n_tokens, d))
        self.encoder = nn.TransformerEncoder(layer(), cfg.enc_layers, enable_nested_tensor=False)
        self.queries = nn.Parameter(0.02 * torch.randn(cfg.rows, d))
        self.decoder = nn.TransformerDecoder(
            nn.TransformerDecoderLayer(d, cfg.heads, cfg.ff, cfg.dropout, batch_first=True), cfg.dec_layers)
        self.head = nn.Linear(d, 6)
        if with_vae:
            self.vae_cls = nn.Parameter(0.02 * torch.randn(1, d))
            self.vae_robot = nn.Linear(6, d)
            self.vae_action = nn.Linear(6, d)
            self.register_buffer("vae_pos", _sinusoid(cfg.rows + 2, d), persistent=False)
            self.vae_encoder = nn.TransformerEncoder(layer(), cfg.vae_layers, enable_nested_tensor=False)
            self.vae_out = nn.Linear(d, 2 * cfg.latent)

    def encode_style(self, xq: torch.Tensor, chunk: torch.Tensor, pad: torch.Tensor | None):
        b = xq.shape[0]
        tokens = torch.cat([self.vae_cls.expand(b, 1, -1), self.vae_robot(xq)[:, None], self.vae_action(chunk)], 1)
        mask = None
        if pad is not None:
            mask = torch.cat([torch.zeros(b, 2, dtype=torch.bool, device=pad.device), pad], 1)
        out = self.vae_encoder(tokens + self.vae_pos, src_key_padding_mask=mask)
        mu, logvar = self.vae_out(out[:, 0]).chunk(2, dim=-1)
        return mu, logvar

    def forward(self, xp, xv, m, xq, xg, image=None, chunk=None, pad=None):
        b = xq.shape[0]
        style = None
        if chunk is not None:
            mu, logvar = self.encode_style(xq, chunk, pad)
            z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
            style = (mu, logvar)
        else:
            z = torch.zeros(b, self.cfg.latent, device=xq.device)
        ball = torch.cat([xp, xv, m[..., None]], -1).reshape(b, -1)
        tokens = [self.latent_in(z)[:, None], self.robot(xq)[:, None], self.ball(ball)[:, None], self.goal(xg)[:, None]]
        if self.cfg.vision:
            f = self.image_proj(self.pool(self.backbone(image)))  # (B, d, h, w)
            tokens.append(f.flatten(2).transpose(1, 2))
        memory = self.encoder(torch.cat(tokens, 1) + self.pos)
        out = self.decoder(self.queries.expand(b, -1, -1), memory)
        return self.head(out), style


def loss(net: ActNet, xp, xv, m, xq, xg, image, chunk, pad) -> torch.Tensor:
    """Masked L1 on the chunk plus kl_weight x KL, per sample mean (ACT's objective)."""
    pred, (mu, logvar) = net(xp, xv, m, xq, xg, image, chunk=chunk, pad=pad)
    keep = (~pad).float()[..., None]
    l1 = ((pred - chunk).abs() * keep).sum() / (keep.sum() * 6).clamp(min=1.0)
    kl = (-0.5 * (1 + logvar - mu**2 - logvar.exp())).sum(-1).mean()
    return l1 + net.cfg.kl_weight * kl
