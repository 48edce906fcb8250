"""The baselines as the controller's policy: a trained ACT or Diffusion Policy checkpoint that answers a
chunk of joint targets (control.chunk) from IMPACT's inputs (the ball's K filtered states, the joints,
the target region) and, for a vision variant, the colour image of the decision frame.

The checkpoint (.npz, as every model here) holds the inference weights (ACT's training-only VAE
encoder is not kept), the config, a model card and the normalisers, applied by `ChunkModel` itself:
positions min-max scaled, velocities and joints standard-scaled (IMPACT's rule, from the training
part); the chunk standard-scaled per joint for ACT (LeRobot's MEAN_STD) and min-max scaled to [-1, 1]
for Diffusion Policy (its samples are clipped there); images per channel from 0..255 by the training
images' mean and standard deviation. The decision frame's image is downscaled and JPEG-coded exactly
as a dataset records it before the encoder sees it, so deployment and training see the same pixels.

One-shot, just-in-time: the controller asks once, at the shot's first hittable frame (where the arm
still rests, as it did in every demonstration), and plays the chunk back; the decision acts only after
its latency (`latency_s`: the p90 this model measured on the reference machine when it was trained;
`bench policies` measures it again).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

import numpy as np

from spikepingpong.control.chunk import CHUNK_DT_S
from spikepingpong.perception.checkpoint import read_npz, write_npz
from spikepingpong.perception.ema import HISTORY

FORMAT = "spikepingpong-chunk-policy"
FORMAT_VERSION = 1
KINDS = ("act", "dp")
MODELS = Path(__file__).resolve().parent.parent / "perception" / "models"
SHIPPED = {name: MODELS / f"{name.replace('-', '_')}.npz" for name in ("act", "act-vision", "dp", "dp-vision")}
OBS_KEYS = ("p_min", "p_span", "v_mean", "v_std", "q_mean", "q_std")
DEFAULT_LATENCY_S = {"act": 0.005, "dp": 0.05}  # s, when a card has no measured latency


@contextmanager
def one_thread():
    """torch on one thread for the block: these nets are small, and a second thread only contends (measured
    here: 6-20x slower with two threads on a busy 2-core machine)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def obs_normaliser(positions, velocities, mask, q) -> dict[str, np.ndarray]:
    """IMPACT's input rule (training.impact.normaliser): positions to [0, 1] by their range, velocities and
    joints standard-scaled (the joints with a 0.05 rad floor: the simulated arm always starts at rest)."""
    m = np.asarray(mask, bool)
    p, v, q = np.asarray(positions, float)[m], np.asarray(velocities, float)[m], np.asarray(q, float)
    return {"p_min": p.min(0), "p_span": np.maximum(p.max(0) - p.min(0), 1e-6), "v_mean": v.mean(0),
            "v_std": np.maximum(v.std(0), 1e-6), "q_mean": q.mean(0), "q_std": np.maximum(q.std(0), 0.05)}


def obs_features(positions, velocities, mask, q, target, norm) -> tuple[np.ndarray, ...]:
    """(xp, xv, m, xq, xg) normalised from raw units, batched: see perception.impact.features."""
    from spikepingpong.perception.impact import features

    return features(positions, velocities, mask, q, target, norm)


def image_input(bgr: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A camera frame (H, W, 3) BGR as a dataset records it: downscaled, JPEG-coded and decoded, RGB
    (h, w, 3) uint8."""
    from spikepingpong.data.images import decode, encode

    return decode(encode(bgr, size))


def config_for(kind: str, cfg: dict):
    if kind == "act":
        from spikepingpong.models.act import ActConfig

        return ActConfig(**cfg)
    if kind == "dp":
        from spikepingpong.models.diffusion import DpConfig

        return DpConfig(**cfg)
    raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")


def build(kind: str, cfg, with_vae: bool = False):
    """The torch module of a baseline (ACT without its training-time VAE encoder unless asked)."""
    if kind == "act":
        from spikepingpong.models.act import ActNet

        return ActNet(cfg, with_vae=with_vae)
    from spikepingpong.models.diffusion import DpNet

    return DpNet(cfg)


def save(path: Path | str, kind: str, cfg, state: dict[str, np.ndarray], norm: dict[str, np.ndarray],
         card: dict) -> None:
    """Write a checkpoint atomically: the inference weights (float32), the normalisers and the card."""
    arrays = {f"w.{k}": np.asarray(v, np.float32) for k, v in state.items() if not k.startswith("vae_")}
    arrays.update({f"norm.{k}": np.asarray(v, float) for k, v in norm.items()})
    write_npz(path, {"format": FORMAT, "format_version": FORMAT_VERSION, "kind": kind, "config": asdict(cfg),
                     "card": card}, arrays)


class ChunkModel:
    """A trained baseline: `predict` (one decision, raw units in, joint targets (rows, 6) rad out)."""

    def __init__(self, path: Path | str, device: str = "cpu"):
        import torch

        self.path = Path(path)
        self.device = device
        data, meta = read_npz(self.path, "ACT / Diffusion Policy")
        if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{self.path}: expected a {FORMAT} v{FORMAT_VERSION} checkpoint, got "
                             f"{meta.get('format')} v{meta.get('format_version')}")
        self.kind = str(meta.get("kind"))
        try:
            self.config = config_for(self.kind, meta["config"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{self.path}: a config this version cannot read ({exc})") from None
        self.meta = meta
        act_keys = ("a_mean", "a_std") if self.kind == "act" else ("a_min", "a_max")
        need = (*OBS_KEYS, *act_keys, *(("img_mean", "img_std") if self.config.vision else ()))
        missing = [k for k in need if f"norm.{k}" not in data]
        if missing:
            raise ValueError(f"{self.path}: the checkpoint lacks its normaliser ({missing})")
        bad = [k for k, v in data.items() if not np.all(np.isfinite(v))]
        if bad:
            raise ValueError(f"{self.path}: non-finite weights or normaliser ({bad[:3]})")
        self.norm = {k[5:]: v for k, v in data.items() if k.startswith("norm.")}
        self.net = build(self.kind, self.config)
        state = {k[2:]: torch.as_tensor(v) for k, v in data.items() if k.startswith("w.")}
        try:
            self.net.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            raise ValueError(f"{self.path}: weights that do not fit the config {self.config} "
                             f"({str(exc).splitlines()[0]})") from None
        self.net.eval().to(device)
        if self.kind == "dp":
            from spikepingpong.models.diffusion import squared_cosine_alpha_bar, timesteps

            self.alpha_bar = squared_cosine_alpha_bar(self.config.train_steps)
            self.steps = timesteps(self.config.train_steps, self.config.infer_steps)

    @property
    def card(self) -> dict:
        return dict(self.meta.get("card", {}))

    def _inputs(self, positions, velocities, mask, q, targets, images):
        import torch

        from spikepingpong import constants as C

        k = self.config.k
        p, v, m, qq = (np.asarray(a) for a in (positions, velocities, mask, q))
        b = len(qq)
        for name, a, shape in (("positions", p, (b, k, 3)), ("velocities", v, (b, k, 3)), ("mask", m, (b, k)),
                               ("joints", qq, (b, 6))):
            if a.shape != shape:
                raise ValueError(f"{self.path.name}: {name}: expected shape {shape} (K = {k}), got {a.shape}")
        bad = [t for t in targets if t not in C.TARGET_NAMES]
        if bad:
            raise ValueError(f"target: expected one of {C.TARGET_NAMES}, got {bad[0]!r}")
        if self.config.vision and images is not None:
            a = np.asarray(images)
            w, h = self.config.image_size
            if a.dtype != np.uint8 or a.shape != (b, h, w, 3):
                raise ValueError(f"{self.path.name}: images: expected ({b}, {h}, {w}, 3) uint8 RGB as recorded, got "
                                 f"{a.shape} {a.dtype}")
        xs = obs_features(positions, velocities, mask, q, targets, self.norm)
        ts = [torch.as_tensor(a, dtype=torch.float32, device=self.device) for a in xs]
        img = None
        if self.config.vision:
            if images is None:
                raise ValueError(f"{self.path}: a vision model needs the decision frame's image")
            a = np.asarray(images, np.float32) / 255.0  # (B, h, w, 3) RGB
            a = (a - self.norm["img_mean"]) / self.norm["img_std"]
            img = torch.as_tensor(a.transpose(0, 3, 1, 2), dtype=torch.float32, device=self.device)
        return ts, img

    def predict_batch(self, positions, velocities, mask, q, targets, images=None, generator=None) -> np.ndarray:
        """Joint targets (B, rows, 6) rad. images: (B, h, w, 3) RGB uint8 as recorded (vision models)."""
        import torch

        (xp, xv, m, xq, xg), img = self._inputs(positions, velocities, mask, q, targets, images)
        with torch.no_grad(), one_thread():
            if self.kind == "act":
                y, _ = self.net(xp, xv, m, xq, xg, img)
                out = y.cpu().numpy() * self.norm["a_std"] + self.norm["a_mean"]
            else:
                from spikepingpong.models.diffusion import sample

                cond = self.net.obs(xp, xv, m, xq, xg, img)
                x = torch.randn(len(xq), self.config.rows, 6, generator=generator).to(self.device)
                y = sample(self.net, cond, x, self.alpha_bar, self.steps).clamp(-1, 1).cpu().numpy()
                lo, hi = self.norm["a_min"], self.norm["a_max"]
                out = (y + 1) / 2 * (hi - lo) + lo
        return out.astype(float)

    def predict(self, positions, velocities, mask, q, target: str, image_rgb=None, generator=None) -> np.ndarray:
        """One decision: (rows, 6) rad."""
        imgs = None if image_rgb is None else np.asarray(image_rgb)[None]
        return self.predict_batch(np.asarray(positions)[None], np.asarray(velocities)[None],
                                  np.asarray(mask)[None], np.asarray(q)[None], [target], imgs, generator)[0]


class ChunkPolicy:
    """The controller's chunk policy (runtime.controller.ChunkPolicy) around a ChunkModel."""

    chunk = True
    chunk_dt_s = CHUNK_DT_S
    revise = False

    def __init__(self, model: ChunkModel | Path | str, predictor: str | None = None):
        self.model = model if isinstance(model, ChunkModel) else ChunkModel(model)
        cfg = self.model.config
        if predictor is not None and cfg.predictor != predictor:
            raise ValueError(f"{self.model.path}: trained on the {cfg.predictor!r} predictor's filter states; the "
                             f"controller runs {predictor!r}")
        if cfg.k != HISTORY:
            raise ValueError(f"{self.model.path}: trained on K = {cfg.k} states, the controller keeps K = {HISTORY}")
        dt = float(self.model.card.get("chunk_dt_s", CHUNK_DT_S))
        if abs(dt - CHUNK_DT_S) > 1e-12:
            raise ValueError(f"{self.model.path}: chunk rows {dt} s apart; the controller plays {CHUNK_DT_S} s")
        self.wants_image = bool(cfg.vision)
        self.latency_s = float(self.model.card.get("latency_p90_s", DEFAULT_LATENCY_S[self.model.kind]))
        self._gen = None
        self.reset(0)

    def reset(self, rng=None) -> None:
        """Seed the sampler's noise from the shot's own stream (Diffusion Policy), so one shot reruns alone."""
        import torch

        seed = int(np.random.default_rng(rng).integers(2**62))
        self._gen = torch.Generator().manual_seed(seed)

    def __call__(self, ctx) -> np.ndarray:
        if ctx.count < 1:
            return np.full((self.model.config.rows, 6), np.nan)
        img = None
        if self.wants_image:
            if ctx.image is None:
                return np.full((self.model.config.rows, 6), np.nan)
            img = image_input(ctx.image, self.model.config.image_size)
        return self.model.predict(ctx.positions, ctx.velocities, ctx.mask, ctx.q, ctx.target, img, self._gen)


def load_policy(spec: str, predictor: str | None = None) -> ChunkPolicy:
    """'act' / 'act-vision' / 'dp' / 'dp-vision' (the shipped models) or a checkpoint path."""
    if spec in SHIPPED:
        path = SHIPPED[spec]
        if not path.is_file():
            kind, vision = spec.split("-")[0], " --vision" if spec.endswith("vision") else ""
            raise ValueError(f"no shipped {spec} model ({path.name}); train one with 'spikepingpong train {kind} "
                             f"DATASET{vision}' and pass it as a path")
        return ChunkPolicy(path, predictor)
    return ChunkPolicy(spec, predictor)


def is_chunk_checkpoint(path: Path | str) -> bool:
    try:
        _, meta = read_npz(Path(path), "model")
    except ValueError:
        return False
    return meta.get("format") == FORMAT


def shipped_training_seeds() -> set[int]:
    seeds: set[int] = set()
    for path in SHIPPED.values():
        if path.is_file():
            _, meta = read_npz(path, "model")
            seeds |= set(meta.get("card", {}).get("session_seeds", []))
    return seeds


__all__ = ["ChunkModel", "ChunkPolicy", "load_policy", "save"]
