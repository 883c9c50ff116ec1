"""Reference policies (spec §3), run in the env under the agent's random draws.

Each is `act(obs, env) -> actions [B, 3]` in the env's action box, with state of its own where it
needs it (`reset(num_envs)` at the start of the episodes):
* `HoverPolicy`: action (−1, 0, 0), speed v_min: what doing nothing earns;
* `FlyToClusterPolicy`: knows its position and the users' (it reads the env's state): straight to
  the cluster centre at up to v_max, then the heuristic height; the upper reference of a navigator;
* `RunAndTumblePolicy`: sees only the RSS observation, as the agent does: it keeps its heading
  while the mean RSS rises and turns when it falls, like a bacterium climbing a gradient;
* `BeliefPolicy`: sees the RSS and its own displacement, and knows the radio model: it flies to
  the most likely place of a Bayes filter over the cluster's position.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from uavbs.config import EnvConfig
from uavbs.sim.actions import toward, velocity_to_action
from uavbs.sim.belief import BeliefFilter
from uavbs.sim.env import UAVBSVectorEnv
from uavbs.sim.reference import heuristic_height


class ReferencePolicy(Protocol):
    name: str

    def reset(self, num_envs: int) -> None: ...

    def act(self, obs: np.ndarray, env: UAVBSVectorEnv) -> np.ndarray: ...


def mean_newest_rss(obs: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    """[B]: the mean over the users of the newest RSS vector, the last of the observation's
    history (before any extras)."""
    k = cfg.num_users
    return obs[:, (cfg.history - 1) * k : cfg.history * k].mean(axis=1)


class HoverPolicy:
    name = "hover"

    def reset(self, num_envs: int) -> None:
        pass

    def act(self, obs: np.ndarray, env: UAVBSVectorEnv) -> np.ndarray:
        if env.cfg.action_map == "affine" and env.cfg.squash == "none":
            actions = np.zeros((obs.shape[0], 3))
            actions[:, 0] = -1.0  # spec §3's hover: speed v_min
            return actions
        return velocity_to_action(np.zeros((obs.shape[0], 3)), env.cfg, env.state.uav[:, 2])


class FlyToClusterPolicy:
    name = "fly-to-cluster"

    def reset(self, num_envs: int) -> None:
        pass

    def act(self, obs: np.ndarray, env: UAVBSVectorEnv) -> np.ndarray:
        cfg, s = env.cfg, env.state
        center = s.center  # this episode's
        user_r = np.linalg.norm(s.users - center[:, None, :], axis=-1)
        target = np.empty_like(s.uav)
        target[:, :2] = center
        target[:, 2] = heuristic_height(user_r, cfg.beamwidth, cfg.h_min, cfg.h_max)
        velocity = (target - s.uav) / cfg.dt
        speed = np.linalg.norm(velocity, axis=1, keepdims=True)
        velocity *= np.minimum(
            1.0, cfg.v_max / np.maximum(speed, 1e-12)
        )  # full speed, no overshoot
        return velocity_to_action(velocity, cfg, env.state.uav[:, 2])


class RunAndTumblePolicy:
    """RSS only: fly level at `speed_fraction` of v_max; every `window` slots compare the window's
    mean observation with the previous window's; a fall turns the heading by `turn` radians
    (alternating sides), a rise keeps it. Above `hover_level` (normalised mean RSS, i.e. close to
    the users) it hovers."""

    name = "run-and-tumble (RSS only)"

    def __init__(
        self,
        window: int = 8,
        turn: float = 2.6,
        speed_fraction: float = 0.5,
        hover_level: float = -0.15,
    ):
        self.window, self.turn, self.speed_fraction, self.hover_level = (
            window,
            turn,
            speed_fraction,
            hover_level,
        )

    def reset(self, num_envs: int) -> None:
        self.heading = np.zeros(num_envs)
        self.previous = np.full(num_envs, -np.inf)
        self.acc = np.zeros(num_envs)
        self.count = 0
        self.side = np.ones(num_envs)

    def act(self, obs: np.ndarray, env: UAVBSVectorEnv) -> np.ndarray:
        cfg = env.cfg
        level = mean_newest_rss(obs, cfg)
        self.acc += level
        self.count += 1
        if self.count == self.window:
            mean = self.acc / self.window
            worse = mean < self.previous
            self.heading = np.where(worse, self.heading + self.side * self.turn, self.heading)
            self.side = np.where(worse, -self.side, self.side)
            self.previous, self.acc, self.count = mean, np.zeros_like(mean), 0
        speed = np.where(level > self.hover_level, 0.0, self.speed_fraction * cfg.v_max)
        velocity = np.stack(
            [speed * np.cos(self.heading), speed * np.sin(self.heading), np.zeros_like(speed)], 1
        )
        return velocity_to_action(velocity, cfg, env.state.uav[:, 2])  # level flight: v_z = 0


class BeliefPolicy:
    """RSS and its own motion only, through a model: a Bayes filter over where the cluster is
    (`uavbs.sim.belief`, the radio model's RSS profile, the UAV's displacement since the start,
    never its position); it flies at h_max towards the posterior's most likely cell. What the
    RSS is worth to a navigator that knows the propagation model."""

    name = "Bayes filter (RSS only, model-based)"
    profile = "model"  # the filter's env.belief_profile, whatever the env's

    def reset(self, num_envs: int) -> None:
        self.filter: BeliefFilter | None = None
        self.num_envs = num_envs

    def act(self, obs: np.ndarray, env: UAVBSVectorEnv) -> np.ndarray:
        cfg, uav = env.cfg, env.state.uav
        if self.filter is None:
            own = cfg.model_copy(update={"belief_profile": self.profile})
            self.filter = BeliefFilter(own, self.num_envs)
            self.filter.reset(np.arange(self.num_envs), uav)
        f = self.filter
        f.update(slice(None), uav, mean_newest_rss(obs, cfg), env.state.wall)
        return velocity_to_action(toward(f.mode_offset(uav), uav[:, 2], cfg), cfg, uav[:, 2])


class CalibratedBeliefPolicy(BeliefPolicy):
    """`BeliefPolicy` with a measured RSS profile (`uavbs.sim.calibration`), not the model's."""

    name = "Bayes filter (RSS only, calibrated)"
    profile = "calibrated"


REFERENCES: dict[str, type] = {
    p.name: p
    for p in (
        HoverPolicy,
        FlyToClusterPolicy,
        RunAndTumblePolicy,
        BeliefPolicy,
        CalibratedBeliefPolicy,
    )
}
