"""The simulated world's parts: the launcher, real human shots, and named scenarios."""

from spikepingpong.sim.human import HumanShots
from spikepingpong.sim.launcher import Launcher, LauncherConfig, Shot
from spikepingpong.sim.scenarios import Scenario, ShotBatch, make_scenario, scenario_names

__all__ = ["HumanShots", "Launcher", "LauncherConfig", "Scenario", "Shot", "ShotBatch", "make_scenario",
           "scenario_names"]
