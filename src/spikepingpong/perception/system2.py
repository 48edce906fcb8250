"""System 2, the spike-trained calibrator of the hit point (DESIGN §6), at run time.

Inputs at a plan: the last K = 10 filtered positions (K, 3) m and velocities (K, 3) m/s with their
mask, and the hit predictor's point (3,) m, all in the table frame. Output: D (2,) mm, the offset in
the stroke's paddle-face frame (x right, y up, as the spike pipeline measures the contact) by which
the paddle centre should move so that the ball meets it: the same sign and frame as the label (the
measured contact offset: where the ball met the face relative to its centre). The controller aims at
the predicted point plus R_face[:, :2] D.

Beyond the paper, a model may also answer the hit time's correction dt (ms; config output
"paddle_face_mm+dt_ms"): when the ball will cross the hitting plane, minus when the predictor says it
will. System 1 is drag-free and takes the table's bounce as frictionless, so before the bounce it puts
the ball at the plane tens of milliseconds early (up to 100 ms for a fast ball with spin), the swing
starts on that, and the right time, known after the bounce, comes too late to re-plan. The label is the
crossing the RGB-D track itself shows (`training.rnn.measured_crossing`), which does not depend on
where the paddle was; the controller meets the ball at the predicted time plus dt.

The network (the paper's): one MLP encoder (ReLU, dropout) per modality, the positions (with their
mask), the velocities (with their mask) and the hit point, each giving one token; a type embedding;
a Transformer encoder (post-norm layers, multi-head self-attention over the three tokens); the mean
token through an MLP head to D. Positions and the hit point are scaled to [0, 1] by the training
set's range and velocities standard-scaled (the paper's normalisation), D is standard-scaled: every
normaliser is stored in the checkpoint and applied here, so the model cannot be fed raw units by
mistake. The checkpoint is a NumPy .npz (weights, normalisers and a JSON config); this forward pass
is plain NumPy (no torch at run time, tens of microseconds a call), checked against the torch model
of `training/system2.py` in the tests.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from spikepingpong._jit import njit
from spikepingpong.control.strike import DEFAULT_STROKE_DEG
from spikepingpong.perception.checkpoint import open_model
from spikepingpong.perception.ema import HISTORY

FORMAT = "spikepingpong-system2"
FORMAT_VERSION = 1
MODELS = Path(__file__).with_name("models")
SHIPPED = {"system1": MODELS / "system2_system1.npz", "physics": MODELS / "system2_physics.npz"}
DECLARED_LATENCY_S = 1e-4  # s charged per call on the simulated clock (bench policies: p50 0.05-0.06, p99 0.09-0.11 ms)


OUTPUTS = {"paddle_face_mm": 2, "paddle_face_mm+dt_ms": 3}  # what the head answers: its width


@dataclass(frozen=True)
class System2Config:
    """The network's shape and what it was trained for (checked at load)."""

    k: int = HISTORY  # states per input
    d_model: int = 64
    heads: int = 4
    layers: int = 2
    ff: int = 128
    hidden: int = 128  # the encoders' and the head's hidden width
    dropout: float = 0.1
    predictor: str = "system1"  # the hit predictor whose point it corrects
    frame: str = "table"  # inputs: table frame, m and m/s
    # D: (lateral, vertical) in the stroke's face frame, mm; "paddle_face_mm+dt_ms" adds the hit time's
    # correction dt (ms: when the ball crosses the hitting plane, minus when the predictor says it does)
    output: str = "paddle_face_mm"
    stroke: str = "fixed"  # the stroke whose face frame D is in: the fixed default stroke (15, 60, 0 deg)

    def __post_init__(self) -> None:
        for name in ("k", "d_model", "heads", "layers", "ff", "hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if self.d_model % self.heads:
            raise ValueError(f"d_model {self.d_model} is not a multiple of heads {self.heads}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"dropout: expected a value in [0, 1), got {self.dropout}")
        if self.output not in OUTPUTS:
            raise ValueError(f"output: expected one of {sorted(OUTPUTS)}, got {self.output!r}")

    @property
    def n_out(self) -> int:
        """The head's outputs: 2 (D) or 3 (D and the hit time's correction)."""
        return OUTPUTS[self.output]

    @property
    def timing(self) -> bool:
        return self.n_out == 3


def features(positions: np.ndarray, velocities: np.ndarray, mask: np.ndarray, hit: np.ndarray,
             norm: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three encoder inputs (B, 4K), (B, 4K), (B, 3) from raw units: positions (B, K, 3) m,
    velocities (B, K, 3) m/s, mask (B, K), hit (B, 3) m, with the checkpoint's normalisers."""
    m = np.asarray(mask, bool)
    p = (np.asarray(positions, float) - norm["p_min"]) / norm["p_span"]
    v = (np.asarray(velocities, float) - norm["v_mean"]) / norm["v_std"]
    p = np.where(m[..., None], p, 0.0)
    v = np.where(m[..., None], v, 0.0)
    h = (np.asarray(hit, float) - norm["h_min"]) / norm["h_span"]
    b = p.shape[0]
    mf = m.astype(float)
    return np.c_[p.reshape(b, -1), mf], np.c_[v.reshape(b, -1), mf], h


def _layer_norm(x: np.ndarray, g: np.ndarray, b: np.ndarray, eps: float = 1e-5) -> np.ndarray:
    mu = x.mean(-1, keepdims=True)
    var = x.var(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + eps) * g + b


def _mlp(x: np.ndarray, w: dict[str, np.ndarray], name: str) -> np.ndarray:
    h = np.maximum(x @ w[f"{name}.0.weight"].T + w[f"{name}.0.bias"], 0.0)
    return h @ w[f"{name}.3.weight"].T + w[f"{name}.3.bias"]


def forward(w: dict[str, np.ndarray], cfg: System2Config, xp: np.ndarray, xv: np.ndarray,
            xh: np.ndarray) -> np.ndarray:
    """The network on normalised inputs: (B, 2) standard-scaled D, or (B, 3) with dt for a timing model.
    The weights use torch's names and (out, in) layout, so this mirrors `training.system2.System2Net`
    operation for operation."""
    tokens = np.stack([_mlp(xp, w, "enc_p"), _mlp(xv, w, "enc_v"), _mlp(xh, w, "enc_h")], axis=1)
    x = tokens + w["type_embedding"]
    b, t, d = x.shape
    nh, dh = cfg.heads, d // cfg.heads
    for i in range(cfg.layers):
        pre = f"layers.{i}."
        qkv = x @ w[pre + "qkv.weight"].T + w[pre + "qkv.bias"]  # (B, T, 3d)
        q, k, v = (qkv[..., j * d:(j + 1) * d].reshape(b, t, nh, dh).transpose(0, 2, 1, 3) for j in range(3))
        att = q @ k.transpose(0, 1, 3, 2) / np.sqrt(dh)
        att = np.exp(att - att.max(-1, keepdims=True))
        att /= att.sum(-1, keepdims=True)
        o = (att @ v).transpose(0, 2, 1, 3).reshape(b, t, d)
        o = o @ w[pre + "out.weight"].T + w[pre + "out.bias"]
        x = _layer_norm(x + o, w[pre + "norm1.weight"], w[pre + "norm1.bias"])
        f = np.maximum(x @ w[pre + "ff1.weight"].T + w[pre + "ff1.bias"], 0.0)
        f = f @ w[pre + "ff2.weight"].T + w[pre + "ff2.bias"]
        x = _layer_norm(x + f, w[pre + "norm2.weight"], w[pre + "norm2.bias"])
    return _mlp(x.mean(axis=1), w, "head")


NORM_KEYS = ("p_min", "p_span", "v_mean", "v_std", "h_min", "h_span", "y_mean", "y_std")


@njit(cache=True)
def _features1(pos, vel, mask, hit, p_min, p_span, v_mean, v_std, h_min, h_span):
    """`features` for one sample, compiled."""
    k = pos.shape[0]
    xp = np.zeros(4 * k)
    xv = np.zeros(4 * k)
    for r in range(k):
        if mask[r]:
            for a in range(3):
                xp[3 * r + a] = (pos[r, a] - p_min[a]) / p_span[a]
                xv[3 * r + a] = (vel[r, a] - v_mean[a]) / v_std[a]
            xp[3 * k + r] = 1.0
            xv[3 * k + r] = 1.0
    return xp, xv, (hit - h_min) / h_span


# reassociation only (no finite-math assumption: a NaN still comes out as NaN, and the controller drops it)
_REASSOC = {"reassoc", "contract", "nsz"}


@njit(cache=True, fastmath=_REASSOC)
def _mv(w, x, b):
    """w (out, in) x + b, accumulated in float64 whatever w's type (exact for float32 weights)."""
    out = np.empty(w.shape[0])
    for j in range(w.shape[0]):
        acc = np.float64(b[j])
        for i in range(x.shape[0]):
            acc += w[j, i] * x[i]
        out[j] = acc
    return out


@njit(cache=True, fastmath=_REASSOC)
def _mv_rows(w, x, b):
    """`_mv` on each row of x (T, in): (T, out), reading each row of w once for all T rows (the weights,
    not the arithmetic, are what a call of a few tokens waits for)."""
    t = x.shape[0]
    out = np.empty((t, w.shape[0]))
    for j in range(w.shape[0]):
        for r in range(t):
            acc = np.float64(b[j])
            for i in range(x.shape[1]):
                acc += w[j, i] * x[r, i]
            out[r, j] = acc
    return out


@njit(cache=True)
def _mlp1(x, w0, b0, w3, b3):
    return _mv(w3, np.maximum(_mv(w0, x, b0), 0.0), b3)


@njit(cache=True)
def _ln1(x, g, b):
    mu = x.mean()
    var = ((x - mu) ** 2).mean()
    return (x - mu) / np.sqrt(var + 1e-5) * g + b


@njit(cache=True)
def _forward1(xp, xv, xh, ep, eph, ev, evh, eh, ehh, types, qkv_w, qkv_b, out_w, out_b, ff1_w, ff1_b, ff2_w,
              ff2_b, norms, hd, hdh, heads):
    """`forward` for one sample, compiled: the same operations (a call costs tens of microseconds instead of
    the hundreds NumPy's per-operation overhead adds up to; `_mv`'s sums may be reordered, a difference of
    about 1e-14), the head's last layer de-normalising (`System2Model._pack`): raw units out."""
    d = types.shape[1]
    x = np.empty((3, d))
    x[0] = _mlp1(xp, ep[0], eph[0], ep[1], eph[1])
    x[1] = _mlp1(xv, ev[0], evh[0], ev[1], evh[1])
    x[2] = _mlp1(xh, eh[0], ehh[0], eh[1], ehh[1])
    x += types
    dh = d // heads
    scale = 1.0 / np.sqrt(dh)
    for i in range(qkv_w.shape[0]):
        qkv = _mv_rows(qkv_w[i], x, qkv_b[i])
        o = np.zeros((3, d))
        for hh in range(heads):
            lo = hh * dh
            for t in range(3):
                att = np.empty(3)
                for u in range(3):
                    att[u] = (qkv[t, lo:lo + dh] * qkv[u, d + lo:d + lo + dh]).sum() * scale
                att = np.exp(att - att.max())
                att /= att.sum()
                for u in range(3):
                    o[t, lo:lo + dh] += att[u] * qkv[u, 2 * d + lo:2 * d + lo + dh]
        y = x + _mv_rows(out_w[i], o, out_b[i])
        for t in range(3):
            y[t] = _ln1(y[t], norms[i, 0], norms[i, 1])
        y = y + _mv_rows(ff2_w[i], np.maximum(_mv_rows(ff1_w[i], y, ff1_b[i]), 0.0), ff2_b[i])
        for t in range(3):
            x[t] = _ln1(y[t], norms[i, 2], norms[i, 3])
    z = (x[0] + x[1] + x[2]) / 3.0
    return _mlp1(z, hd[0], hdh[0], hd[1], hdh[1])


class System2Model:
    """A trained System 2 from its checkpoint: ``predict`` on raw units, batched."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        data, self.meta, self.config = open_model(self.path, "System 2", FORMAT, FORMAT_VERSION, System2Config)
        missing = [k for k in NORM_KEYS if "norm." + k not in data]
        if missing:
            raise ValueError(f"{self.path}: the checkpoint lacks its normaliser ({missing})")
        self.norm = {k: data.pop("norm." + k) for k in NORM_KEYS}
        self.weights = data
        bad = [k for k, v in {**self.weights, **self.norm}.items() if not np.all(np.isfinite(v))]
        if bad:
            raise ValueError(f"{self.path}: non-finite weights or normaliser ({bad[:3]})")
        try:
            self._norm64 = tuple(np.ascontiguousarray(self.norm[k], dtype=np.float64) for k in NORM_KEYS)
            self._packed = self._pack()
            k = self.config.k
            probe = self.predict_one(np.zeros((k, 3)), np.zeros((k, 3)), np.ones(k, bool), np.zeros(3))
            ref = self.predict(np.zeros((1, k, 3)), np.zeros((1, k, 3)), np.ones((1, k), bool), np.zeros((1, 3)))[0]
        except (KeyError, ValueError, IndexError, TypeError) as exc:
            raise ValueError(f"{self.path}: weights that do not fit the config {self.config} ({exc})") from None
        if probe.shape != (self.config.n_out,) or not np.allclose(probe, ref, atol=1e-6):
            raise ValueError(f"{self.path}: weights that do not fit the config (the two forward passes disagree)")

    def _pack(self) -> tuple:
        """The weights as _forward1's arguments, contiguous: float32 where every weight is a float32 value
        (a checkpoint trained in torch: the cast is exact, and the pass, accumulating in float64, computes
        what it would with float64 copies while reading half the bytes), float64 otherwise; the head's last
        layer, float64, with the output's de-normalisation folded in (y std-scaled: (W h + b) y_std + y_mean
        is (y_std W) h + (b y_std + y_mean)), so the pass returns raw units."""
        exact = all(np.array_equal(v.astype(np.float32), v) for v in self.weights.values())
        dtype = np.float32 if exact else np.float64
        w = {k: np.ascontiguousarray(v, dtype=dtype) for k, v in self.weights.items()}
        y_mean, y_std = self._norm64[6], self._norm64[7]
        w["head.3.weight"] = np.ascontiguousarray(self.weights["head.3.weight"] * y_std[:, None], dtype=np.float64)
        w["head.3.bias"] = np.asarray(self.weights["head.3.bias"] * y_std + y_mean, dtype=np.float64)
        L = self.config.layers

        def enc(name: str) -> tuple:
            return ((w[f"{name}.0.weight"], w[f"{name}.3.weight"]), (w[f"{name}.0.bias"], w[f"{name}.3.bias"]))

        def stack(key: str) -> np.ndarray:
            return np.ascontiguousarray(np.stack([w[f"layers.{i}.{key}"] for i in range(L)]))

        norms = np.ascontiguousarray(np.stack([np.stack([w[f"layers.{i}.norm1.weight"], w[f"layers.{i}.norm1.bias"],
                                                         w[f"layers.{i}.norm2.weight"], w[f"layers.{i}.norm2.bias"]])
                                               for i in range(L)]))
        return (*enc("enc_p"), *enc("enc_v"), *enc("enc_h"), w["type_embedding"], stack("qkv.weight"),
                stack("qkv.bias"), stack("out.weight"), stack("out.bias"), stack("ff1.weight"), stack("ff1.bias"),
                stack("ff2.weight"), stack("ff2.bias"), norms, *enc("head"), self.config.heads)

    def predict_one(self, positions: np.ndarray, velocities: np.ndarray, mask: np.ndarray,
                    hit: np.ndarray) -> np.ndarray:
        """D (2,) mm, and for a timing model dt (ms) after it, for one context (the controller's call):
        the compiled forward pass."""
        n = self._norm64
        xp, xv, xh = _features1(np.asarray(positions, np.float64), np.asarray(velocities, np.float64),
                                np.asarray(mask, np.bool_), np.asarray(hit, np.float64), *n[:6])
        return _forward1(xp, xv, xh, *self._packed)

    @property
    def card(self) -> dict:
        return dict(self.meta.get("card", {}))

    def check(self, k: int, predictor: str) -> None:
        """Refuse a model trained for another history length or hit predictor (frames and units are
        fixed; D's face frame is the training stroke's, which the controller converts from)."""
        c = self.config
        if c.stroke != "fixed":
            raise ValueError(f"{self.path}: D is in the face frame of the {c.stroke!r} stroke; only models "
                             "trained with the fixed stroke (whose face frame is known) can be deployed")
        if c.k != k:
            raise ValueError(f"{self.path}: trained on K = {c.k} states, the controller keeps K = {k}")
        if c.predictor != predictor:
            raise ValueError(f"{self.path}: trained to correct the {c.predictor!r} predictor, the controller "
                             f"uses {predictor!r}")
        if c.frame != "table" or c.output not in OUTPUTS:
            raise ValueError(f"{self.path}: inputs in {c.frame!r} and output {c.output!r}; expected 'table' "
                             f"and one of {sorted(OUTPUTS)}")

    def predict(self, positions: np.ndarray, velocities: np.ndarray, mask: np.ndarray, hit: np.ndarray) -> np.ndarray:
        """D (B, 2) mm (and for a timing model dt ms: (B, 3)) from raw positions (B, K, 3) m, velocities
        (B, K, 3) m/s, mask (B, K), hit (B, 3) m."""
        xp, xv, xh = features(positions, velocities, mask, hit, self.norm)
        return forward(self.weights, self.config, xp, xv, xh) * self.norm["y_std"] + self.norm["y_mean"]


class System2Correction:
    """The controller's HitCorrection: System 2 on the StrokeContext at each plan or re-plan.

    D is in the face frame of the stroke the model was trained with (`face_stroke_deg`, the fixed default
    stroke); the controller re-expresses it in the face frame of the stroke it strikes with (the part of
    the same shift of the aim that lies in that face's plane), so one model serves any stroke policy."""

    latency_s = DECLARED_LATENCY_S
    face_stroke_deg = DEFAULT_STROKE_DEG

    def __init__(self, model: System2Model | Path | str, predictor: str = "system1"):
        self.model = model if isinstance(model, System2Model) else System2Model(model)
        self.model.check(HISTORY, predictor)
        self.calls = 0

    def __call__(self, ctx) -> np.ndarray:
        """D (2,) mm, or for a timing model (3,): D and dt ms (the controller meets the ball dt later)."""
        self.calls += 1
        if ctx.count < 1:
            return np.full(self.model.config.n_out, np.nan)
        return self.model.predict_one(ctx.positions, ctx.velocities, ctx.mask, ctx.hit_point)


def load_correction(spec: str, predictor: str) -> System2Correction | None:
    """--system2: 'shipped' (the packaged model for this predictor), 'none', or a checkpoint path."""
    if spec == "none":
        return None
    if spec == "shipped":
        path = SHIPPED.get(predictor)
        if path is None or not path.is_file():
            raise ValueError(f"no shipped System 2 model for the {predictor!r} predictor; train one with "
                             "'spikepingpong train system2' and pass it as --system2 PATH, or use --system2 none")
        return System2Correction(path, predictor)
    return System2Correction(spec, predictor)


def config_dict(cfg: System2Config) -> dict:
    return asdict(cfg)
