"""The scenario as a Gymnasium environment over the direct engine: ``unvail/Relay-v0``.

One step is one event of SPEC.md: the agent chooses the UE to serve, the move follows the
paper's movement rule (the shorter way round toward the UE's sector), and the engine runs steps
3-7 and the next event's arrivals with the very model objects the ROS nodes run
(``unvail_model.engine.RunStepper``). With the expert's choices an episode is, event for
event, the direct engine's run of the same seed (tests/test_env.py).

Spaces (``docs/env.md``):

- observation, a ``Dict``: ``queue_lengths`` (N packets, ``Box`` 0..queue_limit), ``active_ue``
  (``Discrete(N + 1)``: the UE served at the previous event, ``N`` at a run's first event),
  ``uav_sector`` (``Discrete(sector_count)``, before the event's move), ``ue_sectors``
  (``MultiDiscrete``), ``battery`` (``Box`` 0..battery_max). ``gymnasium.wrappers.
  FlattenObservation`` turns it into one vector (one-hot for the discrete parts);
- action: ``Discrete(N)``, the UE to serve.

Rewards (``reward=``), per step unless said:

- ``"delivered"``: 1 when a packet is relayed;
- ``"drops"``: minus the packets the UEs dropped while the step's service (or decision
  delay) ran, the next event's arrivals: the drops this decision let happen;
- ``"energy"``: minus the event's energy (0.005, + 0.1 for a move, + 1.0 for a switch);
- ``"edt"``: the frame's EDT at the event that closes it (SPEC.md, bytes per second and energy
  unit), 0 elsewhere: sparse, and spread over orders of magnitude (1 / (1 + drops));
- ``"weighted"`` (the default, the RL baseline's): ``delivered - drops - 0.5 energy -
  service time``, weights in ``weights=``: a relayed packet counts less the longer its
  service (the distance penalty), a switch costs half a packet.

An episode is one run of ``frames`` frames (default: the scenario's; ``frames=1`` for
one-frame episodes). ``reset(seed=s)`` starts run 0 of the scenario with seed ``s``;
``reset()`` the next run of the same seed (run 1, 2, ... as a data set's runs), and
``options={"run": r}`` run ``r``; ``options={"scenario": cfg}`` switches to another scenario
of the same layout (UEs, sectors, queue limit), say other arrival rates. The episode is
``terminated`` when the battery is empty and ``truncated`` when its frames are done.
``info`` holds ``run``, ``event``, ``time``, at the step that closes a frame ``frame_metrics``
(that ``frames.csv`` row), and after ``reset`` ``dropped``, the drops before the first decision
(no step's reward counts them).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from unvail_model import PAPER, ScenarioConfig
from unvail_model.engine import RunStepper
from unvail_model.expert import expert_ue
from unvail_model.metrics import FrameMetrics
from unvail_model.orbit import movement_rule

from .rl_config import REWARDS, RewardWeights

__all__ = ["ENV_ID", "REWARDS", "RewardWeights", "RelayEnv", "register"]

ENV_ID = "unvail/Relay-v0"


class RelayEnv(gym.Env[dict[str, Any], Any]):
    """One run of the scenario, one UAV decision per step (see the module docstring)."""

    metadata = {"render_modes": []}  # noqa: RUF012 (Gymnasium's own convention)

    def __init__(self, scenario: ScenarioConfig | None = None, *, frames: int | None = None,
                 reward: str = "weighted", weights: RewardWeights | None = None) -> None:
        s = PAPER if scenario is None else scenario
        if reward not in REWARDS:
            raise ValueError(f"reward {reward!r} is not one of {', '.join(REWARDS)}")
        frames = s.frames if frames is None else frames
        if frames < 1:
            raise ValueError(f"frames must be at least 1, not {frames}")
        self.scenario, self.frames, self.reward_name = s, frames, reward
        self.weights = weights or RewardWeights()
        n, sectors = s.ue_count, s.sector_count
        self.observation_space = spaces.Dict({
            "queue_lengths": spaces.Box(0.0, float(s.queue_limit), (n,), np.float32),
            "active_ue": spaces.Discrete(n + 1),
            "uav_sector": spaces.Discrete(sectors),
            "ue_sectors": spaces.MultiDiscrete([sectors] * n),
            "battery": spaces.Box(0.0, float(s.battery_max), (1,), np.float32),
        })
        self.action_space = spaces.Discrete(n)
        self._n, self._sectors = n, sectors
        self._run = -1
        self._seed = s.seed
        self._stepper: RunStepper | None = None
        self._ue_sectors = np.zeros(n, np.int64)
        self._reward = {"weighted": self._weighted, "delivered": self._delivered,
                        "drops": self._drops, "energy": self._energy, "edt": self._edt}[reward]

    # -- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, Any],
                                                              dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._seed, self._run = int(seed), -1
        run = self._run + 1
        if options and "run" in options:
            run = int(options["run"])
            if run < 0:
                raise ValueError(f"options['run'] must be >= 0, not {run}")
        self._run = run
        if options and "scenario" in options:   # another scenario of the same layout
            self._use(options["scenario"])
        scenario = self.scenario if self._seed == self.scenario.seed else \
            self.scenario.replace(seed=self._seed)
        self._stepper = st = RunStepper(scenario, run, self.frames)
        self._ue_sectors = np.asarray(st.sectors, np.int64)
        # the drops before the first decision (no step's reward counts them)
        return self._observe(st), {"run": run, "event": 0, "time": st.t, "dropped": st.dropped}

    def step(self, action: int) -> tuple[dict[str, Any], SupportsFloat, bool, bool,
                                         dict[str, Any]]:
        st = self._stepper
        if st is None:
            raise RuntimeError("call reset() before step()")
        k = int(action)
        if not 0 <= k < self._n:
            raise ValueError(f"action {action!r} is not a UE: allowed 0..{self._n - 1}")
        uav = st.uav
        closed = st.step(k, movement_rule(uav.sector, st.sectors[k], self._sectors))
        info: dict[str, Any] = {"run": st.run, "event": st.event, "time": st.t}
        if st.end_reason is not None:   # the run's last frame closes with its last event
            last = st.metrics.close_frame()
            closed = last if last is not None else closed
        if closed is not None:
            info["frame_metrics"] = closed
        # the drops while this event's service ran: the next event's arrivals (none after the
        # run's last event)
        drops = st.dropped if st.end_reason is None else 0
        reward = self._reward(st, closed, drops)
        terminated = st.end_reason == "battery_depleted"
        truncated = st.end_reason == "completed"
        return self._observe(st), reward, terminated, truncated, info

    def _use(self, scenario: ScenarioConfig) -> None:
        s = self.scenario
        for what in ("ue_count", "sector_count", "queue_limit"):
            if getattr(scenario, what) != getattr(s, what):
                raise ValueError(f"options['scenario'] has {what} {getattr(scenario, what)}; "
                                 f"the environment's spaces were made for {getattr(s, what)}")
        if scenario.battery_max > s.battery_max:
            raise ValueError("options['scenario'] has a larger battery_max than the "
                             "environment's observation space allows")
        self.scenario = scenario

    def expert_action(self) -> int:
        """The expert's choice at the current event (SPEC.md's rule on what the agent sees):
        a baseline to compare with, and the actions under which an episode is the direct
        engine's run."""
        st = self._stepper
        if st is None:
            raise RuntimeError("call reset() before expert_action()")
        s = self.scenario
        return expert_ue(st.queue_lengths, st.uav.active_ue, s.queue_limit, s.overflow_margin,
                         s.service_threshold)

    # -- observation and rewards -----------------------------------------------------------
    def _observe(self, st: RunStepper) -> dict[str, Any]:
        uav = st.uav
        active = uav.active_ue
        return {
            "queue_lengths": np.array(st.queue_lengths, np.float32),
            "active_ue": np.int64(self._n if active < 0 else active),
            "uav_sector": np.int64(uav.sector),
            "ue_sectors": self._ue_sectors.copy(),
            "battery": np.array([uav.battery], np.float32),
        }

    def _weighted(self, st: RunStepper, closed: FrameMetrics | None, drops: int) -> float:
        w = self.weights
        return (w.delivered * st.delivered - w.drops * drops - w.energy * st.energy
                - w.time * st.service_time)

    @staticmethod
    def _delivered(st: RunStepper, closed: FrameMetrics | None, drops: int) -> float:
        return 1.0 if st.delivered else 0.0

    @staticmethod
    def _drops(st: RunStepper, closed: FrameMetrics | None, drops: int) -> float:
        return -float(drops)

    @staticmethod
    def _energy(st: RunStepper, closed: FrameMetrics | None, drops: int) -> float:
        return -st.energy

    @staticmethod
    def _edt(st: RunStepper, closed: FrameMetrics | None, drops: int) -> float:
        return closed.edt if closed is not None else 0.0


def register() -> None:
    """Register ``unvail/Relay-v0`` with Gymnasium (done on import of this module):
    ``gymnasium.make("unvail/Relay-v0", scenario=..., frames=..., reward=...)``."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point=f"{__name__}:RelayEnv")


register()
