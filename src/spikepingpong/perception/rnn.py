"""The RNN-based hit predictor of the paper's tables, at run time: an Elman RNN over the last K filtered
states that says where (x, z) and when the ball crosses the hitting plane. It is trained on what a team
without a spike camera has, the RGB-D trajectory's own crossing (`training/rnn.py`), and replaces
System 1 (+ System 2) as the hit-point predictor (`--predictor rnn`, after the EMA filter).

Inputs per step: the position (min-max scaled), the velocity (standard-scaled) and the mask flag;
output (x, z, dt) standard-scaled, dt the time from the last state to the crossing. The normalisers
live in the checkpoint (.npz) and are applied here; the forward pass is NumPy (tens of microseconds).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spikepingpong import constants as C
from spikepingpong.perception.checkpoint import read_npz
from spikepingpong.perception.ema import HISTORY
from spikepingpong.perception.system1 import HitPrediction, NoHit, Workspace

FORMAT = "spikepingpong-rnn-hit"
FORMAT_VERSION = 1
SHIPPED = Path(__file__).with_name("models") / "rnn_hit.npz"
NORM_KEYS = ("p_min", "p_span", "v_mean", "v_std", "y_mean", "y_std")
DECLARED_LATENCY_S = 1e-4


def rnn_inputs(positions: np.ndarray, velocities: np.ndarray, mask: np.ndarray, norm: dict) -> np.ndarray:
    """(B, K, 7) steps from raw positions (B, K, 3) m, velocities (B, K, 3) m/s and the mask (B, K)."""
    m = np.asarray(mask, bool)[..., None]
    p = np.where(m, (np.asarray(positions, float) - norm["p_min"]) / norm["p_span"], 0.0)
    v = np.where(m, (np.asarray(velocities, float) - norm["v_mean"]) / norm["v_std"], 0.0)
    return np.concatenate([p, v, m.astype(float)], axis=-1)


class RnnHitModel:
    """A trained RNN hit predictor from its checkpoint."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        data, meta = read_npz(self.path, "hit-predictor (RNN)")
        if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{self.path}: expected a {FORMAT} v{FORMAT_VERSION} checkpoint")
        if meta.get("k") != HISTORY:
            raise ValueError(f"{self.path}: trained on K = {meta.get('k')} states, the controller keeps K = {HISTORY}")
        if meta.get("y_hit") is not None and abs(float(meta["y_hit"]) - C.HITTING_PLANE_Y) > 1e-9:
            raise ValueError(f"{self.path}: trained for the plane y = {meta['y_hit']}, not {C.HITTING_PLANE_Y}")
        self.meta = meta
        try:
            self.norm = {k: data.pop("norm." + k) for k in NORM_KEYS}
        except KeyError:
            raise ValueError(f"{self.path}: the checkpoint lacks its normaliser") from None
        self.w = data

    @property
    def card(self) -> dict:
        return dict(self.meta.get("card", {}))

    def predict(self, positions: np.ndarray, velocities: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(B, 3): x m, z m, dt s to the crossing, from raw states."""
        x = rnn_inputs(positions, velocities, mask, self.norm)
        w = self.w
        h = np.zeros((x.shape[0], w["rnn.weight_hh_l0"].shape[0]))
        for t in range(x.shape[1]):  # Elman: h = tanh(W_ih x + b_ih + W_hh h + b_hh)
            h = np.tanh(x[:, t] @ w["rnn.weight_ih_l0"].T + w["rnn.bias_ih_l0"] + h @ w["rnn.weight_hh_l0"].T
                        + w["rnn.bias_hh_l0"])
        y = h @ w["head.weight"].T + w["head.bias"]
        return y * self.norm["y_std"] + self.norm["y_mean"]


class RnnHitPredictor:
    """The controller's hit predictor for `predictor="rnn"`: the model on the filter's last K states."""

    latency_s = DECLARED_LATENCY_S

    def __init__(self, model: RnnHitModel | Path | str = SHIPPED, workspace: Workspace | None = None):
        self.model = model if isinstance(model, RnnHitModel) else RnnHitModel(model)
        self.workspace = workspace or Workspace()

    def __call__(self, positions: np.ndarray, velocities: np.ndarray, mask: np.ndarray, t: float,
                 v_last: np.ndarray) -> HitPrediction:
        """The crossing from the history (K, 3) x 2 and its mask; t: the last state's time (s)."""
        if v_last[1] >= 0:
            return HitPrediction(np.full(3, np.nan), np.nan, 0, False, NoHit.MOVING_AWAY)
        x, z, dt = self.model.predict(positions[None], velocities[None], mask[None])[0]
        point = np.array([x, C.HITTING_PLANE_Y, z])
        if not np.all(np.isfinite(point)) or not np.isfinite(dt) or dt <= 0:
            return HitPrediction(point, t + dt, 0, False, NoHit.MOVING_AWAY)
        if not self.workspace.contains(float(x), float(z)):
            return HitPrediction(point, t + dt, 0, False, NoHit.OUTSIDE)
        return HitPrediction(point, t + float(dt), 0, True)
