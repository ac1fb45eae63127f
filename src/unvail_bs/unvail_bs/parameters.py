"""The BS node's own parameters (beyond the scenario's), declared and checked in one place:
an invalid value is one ``ConfigError`` line naming it and what is allowed."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from unvail_model.errors import ConfigError
from unvail_ros.params import declare, get

__all__ = ["BsParameters", "declare_bs_parameters"]


@dataclass(frozen=True)
class BsParameters:
    output_dir: str | None
    discovery_timeout: float
    extra_subscribers: int
    first_run: int
    telemetry_period: int
    response_timeout: float
    rejoin_timeout: float
    resume: bool
    max_attempts: int
    session_watchers: int
    recorder: bool = False


def declare_bs_parameters(node: Any) -> BsParameters:
    """Declare the BS's parameters on ``node`` and return their checked values."""
    declare(node, "output_dir", "", "write frames.csv and summary.json here ('' : don't)")
    declare(node, "discovery_timeout", 60.0,
            "seconds to wait for every protocol topic to be matched before giving up")
    declare(node, "extra_subscribers", 0,
            "extra subscribers (e.g. a recorder) every topic must have before starting")
    declare(node, "recorder", False,
            "a unvail recorder (recorder_node) is one of the extra subscribers: wait for its "
            "heartbeat and /recorder/progress before the first event, and end each run only "
            "once it holds all of it (a graph that exits 0 has a complete bag)")
    declare(node, "first_run", 0, "index of the first run (runs first_run .. +runs-1)")
    declare(node, "telemetry_period", 10,
            "poll every UE, and ask for its position, every this many events; 0: off")
    declare(node, "response_timeout", 5.0,
            "wall seconds without an answer before the BS reports the node it waits for")
    declare(node, "rejoin_timeout", 30.0,
            "wall seconds to wait for a lost node to come back before exiting with code 4")
    declare(node, "resume", False,
            "continue output_dir after its last completed run (a BS that was killed)")
    declare(node, "max_attempts", 10,
            "attempts of one run (1 + re-runs after faults) before the BS gives up")
    declare(node, "session_watchers", 0,
            "readers of /bs/session_end (the session watchers of other hosts' unvail launch) "
            "to wait for before the first event")
    first_run, extra = int(get(node, "first_run")), int(get(node, "extra_subscribers"))
    discovery = float(get(node, "discovery_timeout"))
    telemetry = int(get(node, "telemetry_period"))
    if first_run < 0 or extra < 0 or discovery <= 0:
        raise ConfigError("parameters 'first_run' and 'extra_subscribers' must be >= 0 and "
                          "'discovery_timeout' > 0")
    if telemetry < 0:
        raise ConfigError(f"parameter 'telemetry_period' = {telemetry} is invalid: allowed "
                          ">= 0 (0 turns telemetry off)")
    timeouts = {k: float(get(node, k)) for k in ("response_timeout", "rejoin_timeout")}
    for k, v in timeouts.items():
        if not v > 0:
            raise ConfigError(f"parameter '{k}' = {v} is invalid: allowed > 0 (wall seconds)")
    recorder = bool(get(node, "recorder"))
    if recorder and extra < 1:
        raise ConfigError("parameter 'recorder' is true but 'extra_subscribers' is 0: the "
                          "recorder is an extra subscriber; set extra_subscribers:=1 (or more)")
    watchers = int(get(node, "session_watchers"))
    if watchers < 0:
        raise ConfigError(f"parameter 'session_watchers' = {watchers} is invalid: allowed >= 0 "
                          "(the number of other hosts that run unvail launch --nodes)")
    attempts = int(get(node, "max_attempts"))
    if attempts < 1:
        raise ConfigError(f"parameter 'max_attempts' = {attempts} is invalid: allowed >= 1")
    out = str(get(node, "output_dir")) or None
    resume = bool(get(node, "resume"))
    if resume and not out:
        raise ConfigError("parameter 'resume' is true but 'output_dir' is empty: resume needs "
                          "the output_dir of the BS to continue")
    return BsParameters(out, discovery, extra, first_run, telemetry,
                        timeouts["response_timeout"], timeouts["rejoin_timeout"], resume,
                        attempts, watchers, recorder)
