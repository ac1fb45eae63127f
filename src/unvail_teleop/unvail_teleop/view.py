"""What the teleop shows and how keys map to commands: no ROS, no curses (tested on its own).

``TeleopView`` is updated from the graph's records (X2 scheduling, relay, decision, battery,
frame metrics); ``render`` turns it into the lines of the screen; ``key_action`` maps a key to
what the teleop does; ``load_script`` reads a scripted demonstration (key presses at events).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from unvail_model.config import ScenarioConfig
from unvail_model.errors import UnvailError
from unvail_model.expert import expert_ue

__all__ = ["TeleopView", "render", "key_action", "load_script", "ScriptError", "KeyAction",
           "FACTORS", "faster", "slower", "min_size", "DECIDED_BY", "SPACE"]

#: ``decided_by`` codes of the ``/uav/decision`` record.
DECIDED_BY = ("default", "human", "autopilot")
#: The real-time factors ``+`` and ``-`` step through (0: as fast as possible, after the last).
FACTORS = (0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
SPACE = "space"
BAR_MIN = 20


class ScriptError(UnvailError):
    """A script of key presses cannot be read; the message names the file and the line."""


def faster(x: float) -> float:
    """The next factor up from ``x`` (after the largest: 0, as fast as possible)."""
    if x == 0:
        return 0.0
    return next((f for f in FACTORS if f > x), 0.0)


def slower(x: float) -> float:
    """The next factor down from ``x`` (from 0, as fast as possible: the largest)."""
    if x == 0:
        return FACTORS[-1]
    return next((f for f in reversed(FACTORS) if f < x), FACTORS[0])


@dataclass(frozen=True)
class KeyAction:
    """What a key does: ``kind`` is ``serve`` (with ``ue``), ``autopilot``, ``pause``,
    ``faster``, ``slower``, ``quit`` or ``unknown``."""

    kind: str
    ue: int = -1


def key_action(key: str, ue_count: int) -> KeyAction:
    """The action of ``key`` (a one-character string, or ``space``)."""
    if key in (" ", SPACE):
        return KeyAction("pause")
    if key.isdigit() and len(key) == 1:
        ue = int(key)
        return KeyAction("serve", ue) if ue < ue_count else KeyAction("unknown")
    return {"a": KeyAction("autopilot"), "A": KeyAction("autopilot"),
            "+": KeyAction("faster"), "=": KeyAction("faster"), "-": KeyAction("slower"),
            "q": KeyAction("quit"), "Q": KeyAction("quit")}.get(key, KeyAction("unknown"))


_SCRIPT_LINE = re.compile(r"^\s*(\d+)\s*[:,\s]\s*(\S+)\s*$")


def load_script(path: str | Path, ue_count: int) -> list[tuple[int, str]]:
    """A scripted demonstration: lines ``EVENT: KEY`` (or ``EVENT,KEY``), ``#`` comments.

    The key is pressed while event ``EVENT`` of the run is on the screen, so a UE chosen then
    is served from event ``EVENT + 1`` on (as when a person presses it). Keys: a UE id, ``a``,
    ``+``, ``-``, ``q``, or any other one character (ignored with a hint, as typed). A script
    cannot pause (no key would come to resume). Returns ``(event, key)`` in file order, sorted
    by event (stable).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ScriptError(f"cannot read script {p}: {err.strerror}") from err
    out: list[tuple[int, str]] = []
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = _SCRIPT_LINE.match(line)
        if m is None:
            raise ScriptError(f"{p}:{number}: {raw.strip()!r} is not 'EVENT: KEY' (e.g. "
                              "'120: 3' serves UE 3 from event 121 on)")
        event, key = int(m.group(1)), m.group(2).strip("'\"")
        if key.lower() in (SPACE, "pause"):
            raise ScriptError(f"{p}:{number}: a script cannot pause (no key would resume "
                              "it); leave the line out")
        if len(key) != 1:
            raise ScriptError(f"{p}:{number}: key {key!r} is not one character (keys: a UE "
                              f"id 0..{ue_count - 1}, a, +, -, q)")
        out.append((event, key))
    out.sort(key=lambda e: e[0])
    return out


@dataclass
class TeleopView:
    """The state the teleop shows, as the last records said."""

    ue_count: int
    queue_limit: int = 200
    overflow_margin: int = 40
    service_threshold: int = 75
    sector_count: int = 36
    frames: int = 0
    real_time_factor: float = 10.0
    run: int = -1
    frame: int = -1
    event: int = -1
    time: float = math.nan
    queues: list[int] = field(default_factory=list)
    sectors: list[int] = field(default_factory=list)
    uav_sector: int = -1
    served: int = -1          # the UE served at the last relayed event
    active: int = -1          # the UE served before the event on screen (-1: a run's first)
    expert_choice: int = -1   # the expert's UE for the event on screen
    drops_in_frame: int = 0
    battery: float = math.nan           # J remaining (relay)
    battery_percentage: float = math.nan  # /uav/battery
    decided_by: str = ""
    commanded: int = -1
    autopilot: bool = False
    paused: bool = False
    finished: bool = False
    frames_done: int = 0
    hint: str = ""

    @classmethod
    def of(cls, scenario: ScenarioConfig, real_time_factor: float) -> TeleopView:
        return cls(ue_count=scenario.ue_count, queue_limit=scenario.queue_limit,
                   overflow_margin=scenario.overflow_margin,
                   service_threshold=scenario.service_threshold,
                   sector_count=scenario.sector_count, frames=scenario.frames,
                   real_time_factor=real_time_factor, uav_sector=scenario.uav_start_sector)

    def on_x2(self, run: int, frame: int, event: int, t: float, queues: Sequence[int],
              sectors: Sequence[int], dropped: int) -> None:
        if run != self.run or event == 0:
            self.active, self.served = -1, -1
        if frame != self.frame or run != self.run:
            self.drops_in_frame = 0
        self.run, self.frame, self.event, self.time = run, frame, event, t
        self.queues, self.sectors = list(queues), list(sectors)
        self.drops_in_frame += dropped
        self.expert_choice = expert_ue(self.queues, self.active, self.queue_limit,
                                       self.overflow_margin, self.service_threshold)

    def on_relay(self, run: int, event: int, ue: int, uav_sector: int, battery: float) -> None:
        self.served, self.active, self.uav_sector, self.battery = ue, ue, uav_sector, battery

    def on_decision(self, decided_by: int, commanded: int, autopilot: bool) -> None:
        self.decided_by = DECIDED_BY[decided_by] if 0 <= decided_by < 3 else "?"
        self.commanded, self.autopilot = commanded, autopilot


def min_size(ue_count: int) -> tuple[int, int]:
    """(columns, lines) the screen needs."""
    return 64, ue_count + 14


def _bar(q: int, limit: int, threshold: int, full_mark: int, width: int) -> str:
    cells = ["#" if (i + 0.5) * limit / width < q else "." for i in range(width)]
    for mark, char in ((threshold, "|"), (full_mark, "!")):
        i = min(width - 1, int(mark * width / limit))
        cells[i] = char
    return "".join(cells)


def _pace(x: float) -> str:
    return "as fast as possible" if x == 0 else f"{x:g}x real time"


def render(v: TeleopView, columns: int, lines: int) -> list[str]:
    """The screen as lines of at most ``columns`` characters (a message if it is too small)."""
    need_c, need_l = min_size(v.ue_count)
    if columns < need_c or lines < need_l:
        return [f"terminal too small: {columns}x{lines}, the teleop needs {need_c}x{need_l}",
                "enlarge the window: the graph waits (q quits)"][:max(lines, 1)]
    out: list[str] = []
    frame = f"{v.frame + 1}/{v.frames}" if v.frame >= 0 else "-"
    pct = "" if math.isnan(v.battery_percentage) else f"{100 * v.battery_percentage:.1f} %, "
    bat = "-" if math.isnan(v.battery) else f"{pct}{v.battery:,.0f} J"
    t = "-" if math.isnan(v.time) else f"{v.time:.1f} s"
    out.append(f"UnVAIL teleop   run {max(v.run, 0)}   frame {frame}   event {max(v.event, 0)}"
               f"   t {t}   battery {bat}")
    state = "PAUSED (space resumes)" if v.paused else _pace(v.real_time_factor)
    if v.finished:
        state = "finished"
    if v.autopilot:
        who = "autopilot (the expert decides; a: take over)"
    elif v.commanded < 0:
        who = "default: the longest queue, until you choose a UE"
    else:
        who = f"you: UE {v.commanded}"
    out.append(f"decides: {who}   pace: {state}")
    if v.event < 0:
        state_line = ("waiting for the graph: no /x2/scheduling yet (the BS, UAV and UEs with "
                      "the same parameter file and ROS_DOMAIN_ID)")
        out.append(state_line)
    else:
        out.append("")
    bar_w = max(BAR_MIN, columns - 44)
    full_mark = v.queue_limit - v.overflow_margin
    scale = " " * 19 + f"0{'':<{bar_w - 1}}{v.queue_limit}"
    mark_at = 19 + min(bar_w - 1, int(v.service_threshold * bar_w / v.queue_limit))
    out.append(scale)
    for i in range(v.ue_count):
        q = v.queues[i] if i < len(v.queues) else 0
        s = v.sectors[i] if i < len(v.sectors) else -1
        tags = []
        if i == v.served:
            tags.append("<- served")
        if i == v.expert_choice:
            tags.append("* expert")
        bar = _bar(q, v.queue_limit, v.service_threshold, full_mark, bar_w)
        out.append(f"UE {i}  sector {s:>2}  [{bar}] {q:>3}  {' '.join(tags)}")
    legend = (f"| {v.service_threshold} packets (serve below it: switch)   "
              f"! {full_mark} ({v.overflow_margin} from full)")
    out.append(" " * max(0, mark_at - 19) + legend if len(legend) < columns else legend)
    out.append(f"drops so far in this frame: {v.drops_in_frame}")
    out.append("")
    ring = ["."] * v.sector_count
    for i, s in enumerate(v.sectors):
        if 0 <= s < v.sector_count:
            ring[s] = str(i) if i < 10 else "+"
    if 0 <= v.uav_sector < v.sector_count:
        ring[v.uav_sector] = "U" if ring[v.uav_sector] == "." else "@"
    out.append(f"ring ({v.sector_count} sectors; U: the UAV, digits: UEs, @: UAV over a UE)")
    out.append("  " + "".join(ring) + f"   UAV in sector {v.uav_sector}")
    expert = f"UE {v.expert_choice}" if v.expert_choice >= 0 else "-"
    served = f"UE {v.served}" if v.served >= 0 else "-"
    out.append(f"served: {served}   the expert would choose: {expert}")
    out.append("")
    out.append(f"keys: 0-{v.ue_count - 1} serve that UE   a autopilot   space pause   "
               "+/- speed   q quit")
    out.append(v.hint)
    return [line[:columns] for line in out[:lines]]
