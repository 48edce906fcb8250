"""IMPACT: the paper's imitation policy from the ball's trajectory, the joints and the target to the stroke.

Inputs (raw units; the checkpoint's normalisers are applied here, by the model itself): the last K
filtered ball states (positions m, velocities m/s, oldest first, with the mask of real rows), the six
joints (rad) and the target region (one-hot over A-D). Each kind has its own MLP encoder (ReLU,
dropout), giving a real token sequence: K trajectory tokens (position and velocity encodings summed,
plus a learned embedding of the row), a robot token and a target token; a Transformer encoder over them
with the missing rows masked out of attention; the masked mean of its outputs through a head to the
three joint adjustments (deg, standard-scaled in training); a model trained on the planner's strokes
also learns the swing speed's change from 1.2 m/s (a fourth output).

The adjustment's meaning is one thing everywhere: stroke = DEFAULT_STROKE_DEG + adjustment, the three
angles of axes 3, 5 and 6 (deg) that `strike.stroke_orientation` turns into the contact orientation.
Collection records the stroke it struck with; training learns stroke - centre; deployment strikes
centre + prediction (the paper's released code applied the perturbation with one sign and the
prediction with the other, and fed raw units to a model trained on normalised ones; neither can happen
here: the normaliser is inside the checkpoint and `ImpactModel` is the only way in).

The variant of the released code, one model per target region (`per-region`), has no target token; its
checkpoint holds the four models under the prefixes "A.", "B.", "C.", "D.".

Beyond the paper, `landing`: the target token encodes a point on the opponent's half (x, y m, scaled by
the half's fixed extents) instead of a region, and training gives each demonstration the point its
return actually landed on (hindsight goals, as goal-conditioned imitation uses; not the same as
`train impact --relabel hindsight`, which relabels the strokes through our physics). The paper's label,
the region a return landed in, tells the model only which quarter a stroke reached: E[stroke | ball,
region] is the mean of every stroke that reached that quarter from that ball, which for a ball whose
natural return is long puts a short target's strokes at the quarter's far edge. The landing point asks
for the stroke that reaches this point from this ball, the inverse that aiming needs. At deployment a
region stands for its centre (`constants.TARGETS`).

Inference: a compiled forward pass of one sample on one core (the controller's call), mirroring the
batched NumPy pass (`forward`, tests) and the torch module (`training.impact.build_net`) operation for
operation, except that the region's target token is encoded once, at load, and the output's
de-normalisation is folded into the head's last layer.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from spikepingpong import constants as C
from spikepingpong._jit import njit
from spikepingpong.control.strike import DEFAULT_STROKE_DEG, StrikeConfig
from spikepingpong.perception.checkpoint import open_model
from spikepingpong.perception.ema import HISTORY, MAX_STRIDE

FORMAT = "spikepingpong-impact"
FORMAT_VERSION = 1
MODELS = Path(__file__).parent / "models"
# the paper's (random demonstrations, System 1's states), its per-region ablation, the one taught by the stroke
# planner (the physics predictor's EKF states), and the paper's demonstrations relabelled in hindsight for every
# region (`training.impact.hindsight`; System 1's states), and the same on the states of an EKF run beside System
# 1's EMA (`train impact --context ekf`; the default for System 1)
SHIPPED = {"onehot": MODELS / "impact.npz", "per-region": MODELS / "impact_per_region.npz",
           "planner": MODELS / "impact_planner.npz", "hindsight": MODELS / "impact_hindsight.npz",
           "hindsight-ekf": MODELS / "impact_hindsight_ekf.npz"}
POLICY_NAMES = {"impact": "onehot", "impact-per-region": "per-region", "impact-planner": "planner",
                "impact-hindsight": "hindsight", "impact-hindsight-ekf": "hindsight-ekf"}
NORM_KEYS = ("p_min", "p_span", "v_mean", "v_std", "q_mean", "q_std", "y_mean", "y_std")
DECLARED_LATENCY_S = 1e-4  # s charged per decision on the simulated clock (bench: below this on one core)
CENTRE = np.asarray(DEFAULT_STROKE_DEG, float)
VARIANTS = ("onehot", "per-region", "landing")
# the "landing" variant's target point scaled by the opponent's half: x over its half width, y from its middle
LANDING_CENTRE = np.array([0.0, C.HALF_LENGTH / 2])
LANDING_SCALE = np.array([C.HALF_WIDTH, C.HALF_LENGTH / 2])
SPEED_CENTRE = StrikeConfig().swing_speed  # m/s: the swing speed of every stroke that does not choose one


@dataclass(frozen=True)
class ImpactConfig:
    k: int = HISTORY
    d_model: int = 32
    heads: int = 4
    layers: int = 2
    ff: int = 64
    hidden: int = 64  # the encoders' and the head's hidden width
    dropout: float = 0.1
    # "onehot": one model, the target region a token; "per-region": a model per region; "landing": one model, the
    # target point a token (trained on where each return landed)
    variant: str = "onehot"
    predictor: str = "system1"  # the filter whose states it was trained on (EMA for system1 and rnn, EKF for physics)
    teacher: str = "random"  # the demonstrations: "random" (the paper's perturbations) or "planner"
    speed: bool = False  # a fourth output, the swing speed's change from SPEED_CENTRE (a planner teacher's)
    # the K trajectory rows are this many accepted states apart, the newest last (1: the last K, the paper's
    # reading; perception.ema.context_rows, beyond the paper)
    stride: int = 1
    # the filter whose states the contexts hold where it is not the predictor's: "EKF" for a model trained on
    # an EKF's states (run beside the EMA, offline from the measurements) under System 1; "" the predictor's
    context_filter: str = ""

    def __post_init__(self) -> None:
        if not 1 <= self.stride <= MAX_STRIDE:
            raise ValueError(f"stride: expected 1 to {MAX_STRIDE} states between the context's rows, got {self.stride}")
        for name in ("k", "d_model", "heads", "layers", "ff", "hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if self.d_model % self.heads:
            raise ValueError(f"d_model {self.d_model} is not a multiple of heads {self.heads}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"dropout: expected a value in [0, 1), got {self.dropout}")
        if self.context_filter not in ("", "EMA", "EKF"):
            raise ValueError(f"context_filter: expected '', 'EMA' or 'EKF', got {self.context_filter!r}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant: expected one of {VARIANTS}, got {self.variant!r}")

    @property
    def prefixes(self) -> tuple[str, ...]:
        return tuple(f"{t}." for t in C.TARGET_NAMES) if self.variant == "per-region" else ("",)

    @property
    def target_token(self) -> bool:
        return self.variant != "per-region"


def target_input(variant: str, targets) -> np.ndarray:
    """The target token's input (B, 4) one-hot of regions 'A'..'D' ("onehot", "per-region"), or (B, 2) for
    "landing": points (x, y) m on the opponent's half, or regions standing for their centres, scaled by the
    half's fixed extents to about [-1, 1] (a constant of the table, not of the data: no normaliser to drift)."""
    if variant != "landing":
        g = np.zeros((len(targets), 4))
        g[np.arange(len(targets)), [C.TARGET_NAMES.index(t) for t in targets]] = 1.0
        return g
    xy = np.array([C.TARGETS[t] if isinstance(t, str) else t for t in targets], float).reshape(len(targets), 2)
    if not np.all(np.isfinite(xy)):
        raise ValueError("target points must be finite")
    return (xy - LANDING_CENTRE) / LANDING_SCALE


def features(positions, velocities, mask, q, target, norm, variant: str = "onehot") -> tuple[np.ndarray, ...]:
    """Normalised inputs (B, K, 3), (B, K, 3), (B, K) float mask, (B, 6) and the target's (`target_input`)
    from raw units: positions (B, K, 3) m, velocities (B, K, 3) m/s, mask (B, K), q (B, 6) rad, target (B,)
    'A'..'D' (or (B, 2) points, m, for the "landing" variant)."""
    m = np.asarray(mask, bool)
    p = np.where(m[..., None], (np.asarray(positions, float) - norm["p_min"]) / norm["p_span"], 0.0)
    v = np.where(m[..., None], (np.asarray(velocities, float) - norm["v_mean"]) / norm["v_std"], 0.0)
    xq = (np.asarray(q, float) - norm["q_mean"]) / norm["q_std"]
    return p, v, m.astype(float), xq, target_input(variant, target)


def _mlp(x, w, name):
    h = np.maximum(x @ w[f"{name}.0.weight"].T + w[f"{name}.0.bias"], 0.0)
    return h @ w[f"{name}.3.weight"].T + w[f"{name}.3.bias"]


def _ln(x, g, b, eps=1e-5):
    mu = x.mean(-1, keepdims=True)
    return (x - mu) / np.sqrt(x.var(-1, keepdims=True) + eps) * g + b


def forward(w: dict[str, np.ndarray], cfg: ImpactConfig, xp, xv, m, xq, xg, prefix: str = "") -> np.ndarray:
    """The network on normalised inputs (batched NumPy): (B, 3) standard-scaled adjustments."""
    w = {k[len(prefix):]: v for k, v in w.items() if k.startswith(prefix)} if prefix else w
    traj = _mlp(xp, w, "enc_p") + _mlp(xv, w, "enc_v") + w["row_embedding"]  # (B, K, d)
    extra = [_mlp(xq, w, "enc_q") + w["type_embedding"][0]]
    if cfg.target_token:
        extra.append(_mlp(xg, w, "enc_g") + w["type_embedding"][1])
    x = np.concatenate([traj, np.stack(extra, axis=1)], axis=1)  # (B, T, d)
    valid = np.concatenate([m, np.ones((len(m), len(extra)))], axis=1) > 0.5  # (B, T)
    b, t, d = x.shape
    nh, dh = cfg.heads, d // cfg.heads
    for i in range(cfg.layers):
        pre = f"layers.{i}."
        qkv = x @ w[pre + "qkv.weight"].T + w[pre + "qkv.bias"]
        q, k, v = (qkv[..., j * d:(j + 1) * d].reshape(b, t, nh, dh).transpose(0, 2, 1, 3) for j in range(3))
        att = q @ k.transpose(0, 1, 3, 2) / np.sqrt(dh)
        att = np.where(valid[:, None, None, :], att, -np.inf)
        att = np.exp(att - att.max(-1, keepdims=True))
        att /= att.sum(-1, keepdims=True)
        o = (att @ v).transpose(0, 2, 1, 3).reshape(b, t, d) @ w[pre + "out.weight"].T + w[pre + "out.bias"]
        x = _ln(x + o, w[pre + "norm1.weight"], w[pre + "norm1.bias"])
        f = np.maximum(x @ w[pre + "ff1.weight"].T + w[pre + "ff1.bias"], 0.0) @ w[pre + "ff2.weight"].T
        x = _ln(x + f + w[pre + "ff2.bias"], w[pre + "norm2.weight"], w[pre + "norm2.bias"])
    pooled = (x * valid[..., None]).sum(1) / valid.sum(1, keepdims=True)
    return _mlp(pooled, w, "head")


@njit(cache=True)
def _features1(pos, vel, mask, q, p_min, p_span, v_mean, v_std, q_mean, q_std):
    """`features` for one sample, compiled: (xp (K, 3), xv (K, 3), mask (K,) float, xq (6,))."""
    k = pos.shape[0]
    xp, xv, m = np.zeros((k, 3)), np.zeros((k, 3)), np.zeros(k)
    for r in range(k):
        if mask[r]:
            m[r] = 1.0
            for a in range(3):
                xp[r, a] = (pos[r, a] - p_min[a]) / p_span[a]
                xv[r, a] = (vel[r, a] - v_mean[a]) / v_std[a]
    return xp, xv, m, (q - q_mean) / q_std


@njit(cache=True)
def _mlp_rows(x, w0, b0, w3, b3):
    """The encoder MLP on each row of x (T, n): (T, d); w0, w3 transposed to (in, out), contiguous."""
    h = np.maximum(x @ w0 + b0, 0.0)
    return h @ w3 + b3


@njit(cache=True)
def _ln_rows(x, g, b):
    out = np.empty_like(x)
    for r in range(x.shape[0]):
        mu = x[r].mean()
        var = ((x[r] - mu) ** 2).mean()
        out[r] = (x[r] - mu) / np.sqrt(var + 1e-5) * g + b
    return out


@njit(cache=True)
def _forward1(xp, xv, m, xq, gtok, has_target, ep, eph, ev, evh, eq, eqh, rows, types, qkv_w, qkv_b, out_w, out_b,
              ff1_w, ff1_b, ff2_w, ff2_b, norms, hd, hdh, heads):
    """`forward` for one sample, compiled (the same operations in the same order), except that the target
    token arrives encoded (`gtok`, its type embedding added: a table of four for the regions) and the head's
    last layer has the output's de-normalisation folded in (`ImpactModel._pack`): raw units out."""
    k = xp.shape[0]
    d = rows.shape[1]
    t = k + (2 if has_target else 1)
    x = np.empty((t, d))
    x[:k] = _mlp_rows(xp, ep[0], eph[0], ep[1], eph[1]) + _mlp_rows(xv, ev[0], evh[0], ev[1], evh[1]) + rows
    x[k] = _mlp_rows(xq.reshape(1, -1), eq[0], eqh[0], eq[1], eqh[1])[0] + types[0]
    if has_target:
        x[k + 1] = gtok
    valid = np.ones(t, np.bool_)
    for r in range(k):
        valid[r] = m[r] > 0.5
    dh = d // heads
    scale = 1.0 / np.sqrt(dh)
    for i in range(qkv_w.shape[0]):
        qkv = x @ qkv_w[i] + qkv_b[i]  # (t, 3d)
        o = np.zeros((t, d))
        att = np.empty(t)
        for hh in range(heads):  # explicit loops: for 12 tokens of 8 they beat a BLAS call per product
            lo = hh * dh
            for a in range(t):
                mx = -np.inf
                for u in range(t):
                    if valid[u]:
                        acc = 0.0
                        for c in range(dh):
                            acc += qkv[a, lo + c] * qkv[u, d + lo + c]
                        att[u] = acc * scale
                        if att[u] > mx:
                            mx = att[u]
                ssum = 0.0
                for u in range(t):
                    if valid[u]:
                        att[u] = np.exp(att[u] - mx)
                        ssum += att[u]
                    else:
                        att[u] = 0.0
                for u in range(t):
                    if att[u] != 0.0:
                        wgt = att[u] / ssum
                        for c in range(dh):
                            o[a, lo + c] += wgt * qkv[u, 2 * d + lo + c]
        x = _ln_rows(x + o @ out_w[i] + out_b[i], norms[i, 0], norms[i, 1])
        f = np.maximum(x @ ff1_w[i] + ff1_b[i], 0.0) @ ff2_w[i]
        x = _ln_rows(x + f + ff2_b[i], norms[i, 2], norms[i, 3])
    pooled = np.zeros(d)
    n = 0.0
    for r in range(t):
        if valid[r]:
            pooled += x[r]
            n += 1.0
    pooled /= n
    return _mlp_rows(pooled.reshape(1, -1), hd[0], hdh[0], hd[1], hdh[1])[0]


class ImpactModel:
    """A trained IMPACT checkpoint: `predict` (batched, raw units) and `predict_one` (the controller's)."""

    _no_token = np.zeros(1)

    def __init__(self, path: Path | str):
        self.path = Path(path)
        data, self.meta, self.config = open_model(self.path, "IMPACT", FORMAT, FORMAT_VERSION, ImpactConfig)
        self.norm: dict[str, dict[str, np.ndarray]] = {}
        self.weights: dict[str, dict[str, np.ndarray]] = {}
        for pre in self.config.prefixes:
            missing = [k for k in NORM_KEYS if f"{pre}norm.{k}" not in data]
            if missing:
                raise ValueError(f"{self.path}: the checkpoint lacks its normaliser ({pre}{missing})")
            self.norm[pre] = {k: data[f"{pre}norm.{k}"] for k in NORM_KEYS}
            self.weights[pre] = {k[len(pre):]: v for k, v in data.items()
                                 if k.startswith(pre) and not k[len(pre):].startswith("norm.")}
        bad = [k for k, v in data.items() if not np.all(np.isfinite(v))]
        if bad:
            raise ValueError(f"{self.path}: non-finite weights or normaliser ({bad[:3]})")
        try:
            self._norm64 = {pre: tuple(np.ascontiguousarray(n[k], dtype=np.float64) for k in NORM_KEYS)
                            for pre, n in self.norm.items()}
            self._packed = {pre: self._pack(w, self._norm64[pre]) for pre, w in self.weights.items()}
            self._tokens = {pre: self._target_tokens(w) for pre, w in self.weights.items()}
            k = self.config.k
            # each region's model, or the one model on a region and, for "landing", on a point (its own path)
            probes = {"per-region": C.TARGET_NAMES, "landing": ("A", np.array(C.TARGETS["A"]))}
            for t in probes.get(self.config.variant, ("A",)):
                probe = self.predict_one(np.zeros((k, 3)), np.zeros((k, 3)), np.ones(k, bool), np.zeros(6), t)
                ref = self.predict(np.zeros((1, k, 3)), np.zeros((1, k, 3)), np.ones((1, k), bool), np.zeros((1, 6)),
                                   [t])[0]
                if probe.shape != (3 + self.config.speed,) or not np.allclose(probe, ref, atol=1e-6):
                    raise ValueError("the two forward passes disagree")
        except (KeyError, ValueError, IndexError, TypeError) as exc:
            raise ValueError(f"{self.path}: weights that do not fit the config {self.config} ({exc})") from None

    def _pack(self, w: dict[str, np.ndarray], norm: tuple) -> tuple:
        """`_forward1`'s weights: every matrix transposed to (in, out), contiguous (it multiplies rows); the
        head's last layer with the output's de-normalisation folded in (y std-scaled: h W + b, times y_std,
        plus y_mean, is h (W y_std) + (b y_std + y_mean)), so the pass returns raw units."""
        w = {k: np.ascontiguousarray(v.T if k.endswith(".weight") and v.ndim == 2 else v, dtype=np.float64)
             for k, v in w.items()}
        y_mean, y_std = norm[6], norm[7]
        w["head.3.weight"] = np.ascontiguousarray(w["head.3.weight"] * y_std)
        w["head.3.bias"] = w["head.3.bias"] * y_std + y_mean
        L = self.config.layers

        def enc(name: str) -> tuple:
            return ((w[f"{name}.0.weight"], w[f"{name}.3.weight"]), (w[f"{name}.0.bias"], w[f"{name}.3.bias"]))

        def stack(key: str) -> np.ndarray:
            return np.ascontiguousarray(np.stack([w[f"layers.{i}.{key}"] for i in range(L)]))

        norms = np.ascontiguousarray(np.stack([np.stack([w[f"layers.{i}.norm1.weight"], w[f"layers.{i}.norm1.bias"],
                                                         w[f"layers.{i}.norm2.weight"], w[f"layers.{i}.norm2.bias"]])
                                               for i in range(L)]))
        return (self.config.target_token, *enc("enc_p"), *enc("enc_v"), *enc("enc_q"), w["row_embedding"],
                w["type_embedding"], stack("qkv.weight"), stack("qkv.bias"), stack("out.weight"), stack("out.bias"),
                stack("ff1.weight"), stack("ff1.bias"), stack("ff2.weight"), stack("ff2.bias"), norms, *enc("head"),
                self.config.heads)

    def _encoded_targets(self, w: dict[str, np.ndarray], targets) -> np.ndarray:
        """The target tokens (B, d) float64 as `forward` builds them: the encoder, then the type embedding."""
        g = target_input(self.config.variant, targets)
        return np.ascontiguousarray(_mlp(g, w, "enc_g") + w["type_embedding"][1], dtype=np.float64)

    def _target_tokens(self, w: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The encoded target token of each region: a function of the region alone, so computed once here,
        not per decision. Empty for the per-region models (no target token)."""
        if not self.config.target_token:
            return {}
        return dict(zip(C.TARGET_NAMES, self._encoded_targets(w, C.TARGET_NAMES), strict=True))

    def _target_token(self, pre: str, target) -> np.ndarray:
        if not self.config.target_token:
            return self._no_token
        if isinstance(target, str):
            return self._tokens[pre][target]
        return self._encoded_targets(self.weights[pre], [target])[0]  # the landing variant's point: now

    def _prefix(self, target) -> str:
        """The weights' prefix for a target: a region 'A'..'D', or for the "landing" variant a point (x, y) m."""
        if self.config.variant == "landing" and not isinstance(target, str):
            xy = np.asarray(target, float)
            if xy.shape != (2,) or not np.all(np.isfinite(xy)):
                raise ValueError(f"target: expected a region {C.TARGET_NAMES} or a finite point (x, y), got {target!r}")
            return ""
        if not isinstance(target, str) or target not in C.TARGETS:
            want = f"one of {C.TARGET_NAMES}" + (" or a point (x, y)" if self.config.variant == "landing" else "")
            raise ValueError(f"target: expected {want}, got {target!r}")
        return f"{target}." if self.config.variant == "per-region" else ""

    def predict(self, positions, velocities, mask, q, targets) -> np.ndarray:
        """Adjustments (B, 3) deg (and the swing speed's, m/s, a fourth column for a `speed` model) from raw
        units (batched NumPy). targets: regions 'A'..'D', or for the "landing" variant points (x, y) m too."""
        targets = list(targets)
        out = np.empty((len(targets), 3 + self.config.speed))
        for pre in self.config.prefixes:
            sel = np.array([self._prefix(t) == pre for t in targets], bool)
            if not sel.any():
                continue
            n = self.norm[pre]
            xp, xv, m, xq, xg = features(np.asarray(positions)[sel], np.asarray(velocities)[sel],
                                         np.asarray(mask)[sel], np.asarray(q)[sel],
                                         [t for t, s in zip(targets, sel, strict=True) if s], n, self.config.variant)
            out[sel] = forward(self.weights[pre], self.config, xp, xv, m, xq, xg) * n["y_std"] + n["y_mean"]
        return out

    def predict_one(self, positions, velocities, mask, q, target) -> np.ndarray:
        """The adjustment (3,) deg (and the speed's, (4,)) for one decision: the compiled features and pass."""
        pre = self._prefix(target)
        xp, xv, m, xq = _features1(np.asarray(positions, np.float64), np.asarray(velocities, np.float64),
                                   np.asarray(mask, np.bool_), np.asarray(q, np.float64), *self._norm64[pre][:6])
        return _forward1(xp, xv, m, xq, self._target_token(pre, target), *self._packed[pre])

    @property
    def card(self) -> dict:
        return dict(self.meta.get("card", {}))


# the filter whose states each predictor's context holds
PREDICTOR_FILTER = {"system1": "EMA", "rnn": "EMA", "physics": "EKF"}


class ImpactPolicy:
    """The controller's StrokePolicy: stroke = centre + IMPACT's adjustment, asked again at each re-plan
    until the swing is committed (`revise`), so the stroke that is struck comes from the latest states:
    the paper's one-shot, just-in-time decision."""

    latency_s = DECLARED_LATENCY_S
    revise = True

    def __init__(self, model: ImpactModel | Path | str, predictor: str | None = None):
        self.model = model if isinstance(model, ImpactModel) else ImpactModel(model)
        # System 1 and the RNN both read the EMA filter's states, the physics predictor the EKF's: a model
        # trained on one EMA predictor's contexts serves the other (the paper's RNN + IMPACT ablation)
        for name in (self.model.config.predictor, predictor):
            if name is not None and name not in PREDICTOR_FILTER:
                raise ValueError(f"{self.model.path}: unknown predictor {name!r}; expected one of "
                                 f"{sorted(PREDICTOR_FILTER)}")
        # the filter whose states it reads: an EKF-trained model under an EMA predictor gets them from an EKF the
        # controller runs beside the EMA on the same measurements (StrokeContext.stroke_context); an EMA-trained
        # one cannot run under the physics predictor, which keeps no EMA
        self.context_filter = self.model.config.context_filter or PREDICTOR_FILTER[self.model.config.predictor]
        if predictor is not None and self.context_filter == "EMA" and PREDICTOR_FILTER[predictor] != "EMA":
            raise ValueError(f"{self.model.path}: trained on the {self.model.config.predictor!r} predictor's filter "
                             f"states (EMA); the controller runs {predictor!r} (EKF states)")
        self._centre = np.r_[CENTRE, SPEED_CENTRE][:3 + self.model.config.speed]  # stroke = centre + adjustment
        if self.model.config.k != HISTORY:
            raise ValueError(f"{self.model.path}: trained on K = {self.model.config.k} states, the controller keeps "
                             f"K = {HISTORY}")
        self.stride = self.model.config.stride  # the controller keeps a trail of states for a stride above 1

    def __call__(self, ctx) -> np.ndarray:
        """The stroke (3,) deg, or (4,) with the swing speed (m/s) for a model that learned it."""
        if ctx.count < 1:
            return np.full(3, np.nan)
        if self.stride == 1:
            ps, vs, mask = ctx.positions, ctx.velocities, ctx.mask
        else:
            ps, vs, n = ctx.strided(self.stride)
            mask = np.arange(len(ps)) >= len(ps) - n
        return self.model.predict_one(ps, vs, mask, ctx.q, ctx.target) + self._centre


def load_policy(spec: str, predictor: str | None = None) -> ImpactPolicy:
    """'impact' / 'impact-per-region' / 'impact-planner' / 'impact-hindsight' (the shipped models) or a checkpoint
    path."""
    if spec in POLICY_NAMES:
        path = SHIPPED[POLICY_NAMES[spec]]
        if not path.is_file():
            raise ValueError(f"no shipped IMPACT model ({path.name}); train one with 'spikepingpong train impact' "
                             "and pass it as a path")
        return ImpactPolicy(path, predictor)
    return ImpactPolicy(spec, predictor)


def shipped_training_seeds() -> set[int]:
    """The session seeds the shipped IMPACT models were trained on (their model cards)."""
    seeds: set[int] = set()
    for path in SHIPPED.values():
        if path.is_file():
            seeds |= set(ImpactModel(path).card.get("session_seeds", []))
    return seeds


def config_dict(cfg: ImpactConfig) -> dict:
    return asdict(cfg)
