"""The ``human`` policy: the UAV serves the UE a person last commanded, as a teleop does.

A person (the teleop UI, ``ros2 topic pub /uav/command std_msgs/msg/Int32 ...``, Foxglove's
Publish panel) commands a UE; the policy serves it at every decision until the next command.
Before the first command it serves the longest queue (the expert's first rule, ties to the
lowest id). With the autopilot on, the expert decides instead, so a person can demonstrate only
the hard moments. Every decision says who made it (``last_decider``): the data set keeps it per
event. No ROS here: the UAV node feeds the commands in.
"""

from __future__ import annotations

from unvail_model.config import ScenarioConfig
from unvail_model.expert import argmax_lowest
from unvail_model.orbit import movement_rule
from unvail_model.policy import ExpertPolicy, Observation

from .errors import PolicyError

__all__ = ["HumanPolicy", "CommandError", "DEFAULT", "HUMAN", "AUTOPILOT", "DECIDERS"]

#: Who decided an event: before the first command (longest queue), the person, the expert.
DEFAULT, HUMAN, AUTOPILOT = "default", "human", "autopilot"
#: The deciders by their code in the ``/uav/decision`` record's ``decided_by`` field.
DECIDERS = (DEFAULT, HUMAN, AUTOPILOT)


class CommandError(PolicyError):
    """A command the policy refuses (a UE that does not exist)."""


class HumanPolicy:
    """Serves the UE last commanded; the longest queue before any command; the expert when the
    autopilot is on. ``ue_count`` bounds the commands (also set by ``reset``)."""

    name = "human"

    def __init__(self, ue_count: int | None = None) -> None:
        self._expert = ExpertPolicy()
        self._sectors = 36
        self.ue_count = ue_count
        self.commanded: int | None = None
        self.autopilot = False
        self.last_decider = DEFAULT
        self.counts = dict.fromkeys(DECIDERS, 0)

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        """A new run. The command and the autopilot stay as the person left them."""
        self._expert.reset(scenario, ue_sectors)
        self._sectors = scenario.sector_count
        self.ue_count = scenario.ue_count

    def command(self, ue: int) -> None:
        """Serve ``ue`` from the next decision on. Raises ``CommandError`` for a UE that does
        not exist (the command is then ignored)."""
        n = self.ue_count
        if isinstance(ue, bool) or not isinstance(ue, int) or ue < 0 or \
                (n is not None and ue >= n):
            allowed = f"0..{n - 1}" if n is not None else ">= 0"
            raise CommandError(f"command for UE {ue!r} refused: no such UE (allowed "
                               f"{allowed}); the UAV keeps its current choice")
        self.commanded = ue

    def set_autopilot(self, on: bool) -> None:
        """``True``: the expert decides until switched off again."""
        self.autopilot = bool(on)

    def decide(self, obs: Observation) -> tuple[int, int]:
        if self.autopilot:
            k, move = self._expert.decide(obs)
            self.last_decider = AUTOPILOT
        else:
            if self.commanded is None:
                k, self.last_decider = argmax_lowest(obs.queue_lengths), DEFAULT
            else:
                k, self.last_decider = self.commanded, HUMAN
            move = movement_rule(obs.uav_sector_before, obs.ue_sectors[k], self._sectors)
        self.counts[self.last_decider] += 1
        return k, move
