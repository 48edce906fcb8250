"""Perception (System 1 and beyond): filters and hitting-plane predictors over timestamped 3-D
measurements. It never imports `sim`: it must run on real recordings."""

from spikepingpong.perception.ekf import BallEkf, EkfConfig
from spikepingpong.perception.ema import EmaFilter, FilterState
from spikepingpong.perception.predict import Flight, evaluate_flight, physics_predict, summarise
from spikepingpong.perception.system1 import HitPrediction, NoHit, Workspace, system1_predict

__all__ = ["BallEkf", "EkfConfig", "EmaFilter", "FilterState", "Flight", "HitPrediction", "NoHit", "Workspace",
           "evaluate_flight", "physics_predict", "summarise", "system1_predict"]
