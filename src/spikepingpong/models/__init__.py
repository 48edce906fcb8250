"""The baselines' networks in plain PyTorch (ACT, Diffusion Policy, the small image encoder) and the policy
that deploys them (`chunk_policy`). Importing this package imports nothing heavy; its modules import torch."""

__all__ = ["act", "chunk_policy", "diffusion", "vision"]
