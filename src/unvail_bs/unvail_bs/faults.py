"""How the BS notices a node that died or stopped answering, holds the graph, and recovers.

The lockstep graph stops as soon as one node stops answering; nothing in the protocol itself
would say so. ``FaultWatch`` watches three things, none of them per event:

- **Heartbeats** on each node's liveliness topic (``unvail_ros.alive``: ``/ue_<i>/alive``,
  ``/uav/alive``, ``/recorder/alive``; one every ``ASSERT_PERIOD_S``). A node whose last
  heartbeat is older than ``LIVELINESS_LEASE_S``, or whose liveliness writer left the graph, is
  lost: a process killed (``kill -9``) or stopped (``kill -STOP``) stops beating; it is alive
  again at its next heartbeat, when it continues or a new process starts.
- **Matched writers**: a *new* writer of the topic a node answers on (``/ue_<i>/bsr``,
  ``/uav/relay``; a recorder's liveliness topic) is a restarted node. The BS counts the writers
  matched to its reader at every look and before it takes an answer, so an answer of a new
  process is never taken for the old one's.
- No DDS status events: with the pinned rmw_fastrtps, taking one can deadlock the process
  (``unvail_ros.graph_node``). Heartbeats and matched counts take no event mutex.
- **A wall-clock bound on the lockstep wait**: a steady timer looks every ``TICK_S`` at the
  event the BS is in and what it still waits for; after ``response_timeout`` seconds without
  progress it logs the node it waits for, with run, frame and event.
- A **recorder** (``extra_subscribers``) is watched like the others once the BS has seen its
  heartbeat; a foreign extra subscriber without one is not watched. (Reliable
  acknowledgements of the BS's writers were tried for it and do not work: Fast DDS readers
  acknowledge in answer to heartbeats, a few per second, so "everything acknowledged" is
  rarely true even of a healthy recorder.)

A lost node **holds** the graph: the BS drops whatever the protocol topics still bring and
waits up to ``rejoin_timeout`` seconds for every node to be alive and matched again. Then it
**re-runs** the interrupted run from its first event as the run's next **attempt**: every
record carries its attempt (``unvail_ros.attempts``), every node acts only on the newest
attempt it has seen and rebuilds its state for the run from the seed at that attempt's first
record, so what a stopped process answers late or a restarted one is handed from
transient-local history cannot enter the re-run, however soon it starts. No wait decides
correctness; the waits here decide only when a node counts as lost or back. An answer that
cannot be right at its event (``BsNode``'s checks against its mirror of the UEs and the UAV's
last relay) is a detected fault, handled in the same way. After ``max_attempts`` attempts of
one run, or if nothing comes back in time, the run ends ``node_lost`` (exit
``EXIT_NODE_LOST``) or ``inconsistent`` (exit ``EXIT_INCONSISTENT``). A stall with every node
alive (a node that answers very late) is not a loss: the late answer continues the run; the BS
gives up after ``response_timeout + rejoin_timeout`` without an answer.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any, Protocol

from rclpy.clock import Clock, ClockType

from unvail_model.summary import Failure
from unvail_ros import topics
from unvail_ros.qos import LIVELINESS_LEASE_S

__all__ = ["FaultWatch", "WatchedBs", "Peer", "EXIT_NOT_READY", "EXIT_NODE_LOST",
           "EXIT_INCONSISTENT", "TICK_S"]

#: Exit code of a BS whose graph never became ready (``discovery_timeout``).
EXIT_NOT_READY = 3
#: Exit code of a BS that lost a node mid-run that did not come back (``rejoin_timeout``).
EXIT_NODE_LOST = 4
#: Exit code of a BS whose run got answers that cannot be right in ``max_attempts`` attempts.
EXIT_INCONSISTENT = 5
#: Seconds between two looks of the watch (steady clock).
TICK_S = 0.1
#: A gap between two looks longer than this: the BS itself did not run (it was stopped, or
#: the machine starved it); that time is not counted as the graph's silence.
_TICK_GAP_S = 1.0
#: After such a gap each node gets this long to be heard again before it counts as lost.
ASSERT_GRACE_S = LIVELINESS_LEASE_S / 2

class WatchedBs(Protocol):
    """What the fault watch needs of the BS (``unvail_bs.bs_node.BsNode`` is one): its graph,
    where the lockstep is and what it waits for, and what it does on a fault (hold, re-run,
    end or lose the run). The watch depends on this, not on the BS's module."""

    n: int
    extra_subscribers: int
    max_attempts: int
    stop_requested: bool
    statuses: list[Any]
    _index: tuple[int, int, int, int, float]
    _waiting: int
    settling: str | None
    _mirrors: list[Any]
    scenario: Any
    _answered: list[bool]
    _attempts: int
    _pacer: Any

    @property
    def confirming(self) -> str | None: ...
    def get_logger(self, *args: Any, **kwargs: Any) -> Any: ...
    def create_timer(self, *args: Any, **kwargs: Any) -> Any: ...
    def get_publishers_info_by_topic(self, *args: Any, **kwargs: Any) -> Any: ...
    def missing_matches(self) -> list[str]: ...
    def recorder_watched(self) -> bool: ...
    def _hold_graph(self, discard: Callable[[bytes], None]) -> None: ...
    def _rerun(self) -> None: ...
    def _end_run(self, reason: str, recorded: bool = False, checked: bool = False) -> None: ...
    def unconfirmed(self) -> int: ...
    def _lose_run(self, reason: str = ..., code: int = ...) -> None: ...


class Peer:
    """A node the BS depends on, as far as its heartbeats and matches tell."""

    __slots__ = ("key", "name", "topic", "alive_topic", "alive", "lost_at", "cause", "seen",
                 "matched", "beat_at", "writers", "answers", "beats")

    def __init__(self, key: str, name: str, topic: str, alive_topic: str) -> None:
        self.key, self.name, self.topic, self.alive_topic = key, name, topic, alive_topic
        self.alive = False       # whether its last heartbeat is within the lease
        self.matched = False     # whether a writer of ``topic`` was ever matched
        self.lost_at: float | None = None   # when it was lost (monotonic), while it is
        self.cause = ""
        self.seen = False        # whether a heartbeat of it ever came
        self.beat_at = 0.0       # when its last heartbeat came (monotonic)
        self.writers = 0         # writers of ``topic`` matched at the last look
        self.answers: Any = None  # the BS's subscription to ``topic`` (bound by the BS)
        self.beats: Any = None    # the BS's subscription to ``alive_topic``


class FaultWatch:
    """The BS's fault detection and recovery (see the module docstring). Created by the BS
    before its protocol endpoints, which take ``subscription_events`` / ``publisher_events``."""

    def __init__(self, bs: WatchedBs, *, response_timeout: float,
                 rejoin_timeout: float) -> None:
        self.bs = bs
        self.response_timeout = response_timeout
        self.rejoin_timeout = rejoin_timeout
        n = bs.n
        self.peers: dict[str, Peer] = {
            f"ue_{i}": Peer(f"ue_{i}", f"UE {i}", topics.bsr_topic(i), topics.ue_alive_topic(i))
            for i in range(n)}
        self.peers["uav"] = Peer("uav", "the UAV", topics.RELAY, topics.UAV_ALIVE)
        if bs.extra_subscribers:
            self.peers["recorder"] = Peer("recorder", "the recorder", topics.RECORDER_ALIVE,
                                          topics.RECORDER_ALIVE)
        self.running = False
        self.held = False
        self.failure: Failure | None = None
        self._hold: tuple[Peer, float, tuple[int, int, int, int, float]] | None = None
        #: the kind of the fault that holds the graph: "node_lost" or "inconsistent"
        self._kind = "node_lost"
        #: every fault detected: (kind, node key, topic, "run r attempt a frame f event e")
        self.detected: list[tuple[str, str, str, str]] = []
        self._last_tick = 0.0
        self._snapshot: tuple[Any, ...] = ()
        self._progress_at = 0.0
        self._stall_logged = False
        self._timer: Any = None
        #: keys of the peers in the BS's own process (``same_process``)
        self._local: set[str] = set()

    # -- heartbeats and matches ----------------------------------------------------------------
    def bind(self, key: str, answers: Any, beats: Any) -> None:
        """The BS's subscriptions to ``key``'s answer topic and liveliness topic."""
        self.peers[key].answers, self.peers[key].beats = answers, beats

    def heartbeat(self, key: str) -> Any:
        """The callback of the BS's subscription to ``key``'s liveliness topic."""
        peer = self.peers[key]

        def on_heartbeat(msg: Any) -> None:
            peer.beat_at = time.monotonic()
            peer.seen = True
            if not peer.alive:
                peer.alive = True
                if self.held:
                    self.bs.get_logger().info(f"{peer.name} is alive again on {peer.alive_topic}")

        return on_heartbeat

    def same_process(self, names: Iterable[str]) -> None:
        """The nodes named ``names`` run in the BS's own process (the in-process graph): they
        cannot be restarted apart from it, so their answers are not looked at for it."""
        self._local |= {name for name in names if name in self.peers}

    def restarted(self, key: str) -> bool:
        """Whether ``key`` was restarted since the last look: a writer of its answer topic is
        matched that was not (then it is lost, and the graph held). The BS asks before it
        takes an answer of ``key``: a new process's writer is matched before its first sample
        is delivered, so its answers are never taken for the old process's."""
        if key in self._local:
            return False
        peer = self.peers[key]
        count = (peer.answers or peer.beats).get_publisher_count()
        if count > peer.writers and peer.matched and self.running:
            peer.writers = count
            self.lost(peer, f"restarted: a new process publishes {peer.topic}")
            return True
        peer.writers = count
        peer.matched = peer.matched or count > 0
        return False

    def _look(self, now: float) -> None:
        """Every tick: who stopped beating or left, and who was restarted."""
        for peer in self.peers.values():
            if peer.alive and (now - peer.beat_at > LIVELINESS_LEASE_S or
                               peer.beats.get_publisher_count() == 0):
                peer.alive = False
                self.lost(peer, f"sent no heartbeat on {peer.alive_topic} for "
                          f"{now - peer.beat_at:.1f} s (process killed, stopped or gone)")
            self.restarted(peer.key)

    def not_alive(self) -> list[str]:
        """The UEs and the UAV whose liveliness writer the BS has not seen alive (start-up:
        a node that has sent its liveliness to the BS has discovered the BS, so it gets the
        BS's first messages at once; a recorder is not waited for here)."""
        return [f"{p.alive_topic}: {p.name} not alive yet" for p in self.peers.values()
                if p.key != "recorder" and not p.alive]

    # -- life cycle ----------------------------------------------------------------------------
    def start(self) -> None:
        """The first run starts: watch from now on."""
        now = time.monotonic()
        self.running = True
        self._progress_at = self._last_tick = now
        self._timer = self.bs.create_timer(TICK_S, self.tick,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))

    def stop(self) -> None:
        self.running = False
        if self._timer is not None:
            self._timer.cancel()

    def discard(self, data: bytes) -> None:
        """The protocol callbacks while the graph is held: whatever comes is of the aborted
        attempt (the re-run has not begun); dropped."""

    # -- detection -----------------------------------------------------------------------------
    def awaited(self) -> tuple[str, str]:
        """``(node key(s), topic(s))`` the lockstep waits for at this moment."""
        bs = self.bs
        if bs.confirming is not None:
            return "recorder", topics.RECORDER_PROGRESS
        if bs.settling is not None:   # the run's answers not checked yet
            missing = [i for i, m in enumerate(bs._mirrors) if m.unconfirmed()]
            return (", ".join(f"ue_{i}" for i in missing),
                    ", ".join(f"{topics.bsr_topic(i)} or {topics.uplink_topic(i)}"
                              for i in missing))
        if bs._waiting > 0:
            missing = [i for i, ok in enumerate(bs._answered) if not ok]
            return (", ".join(f"ue_{i}" for i in missing),
                    ", ".join(topics.arrivals_topic(i) for i in missing))
        return "uav", topics.RELAY

    def where(self, index: tuple[int, int, int, int, float] | None = None) -> str:
        run, attempt, frame, event, _ = index if index is not None else self.bs._index
        return f"run {run} attempt {attempt} frame {frame} event {event}"

    def _node_names(self, topic: str) -> str:
        try:
            infos = self.bs.get_publishers_info_by_topic(topic)
        except Exception:  # the graph API is informative only
            return ""
        names = sorted({f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos})
        return f" (node {', '.join(names)})" if names else ""

    def _hold_now(self, peer: Peer, now: float, kind: str) -> None:
        self.held = True
        self._kind = kind
        self._hold = (peer, now, self.bs._index)
        self.bs._hold_graph(self.discard)

    def lost(self, peer: Peer, cause: str) -> None:
        """``peer`` died, stopped or restarted: hold the graph (once per fault)."""
        now = time.monotonic()
        if peer.lost_at is None:
            peer.lost_at, peer.cause = now, cause
        if not self.running:
            return
        if self.held:
            self.bs.get_logger().warning(f"{peer.name} {cause} (the graph is held)")
            return
        self._hold_now(peer, now, "node_lost")
        self.detected.append(("node_lost", peer.key, peer.alive_topic, self.where()))
        key, topic = self.awaited()
        self.bs.get_logger().error(
            f"{self.where()}: {peer.name}{self._node_names(peer.topic)} {cause}; the BS was "
            f"waiting for {key} on {topic}. It holds the graph and waits up to "
            f"{self.rejoin_timeout:g} s for the node to come back, then re-runs run "
            f"{self.bs._index[0]} from its first event (or exits with code {EXIT_NODE_LOST}).")

    def inconsistent(self, key: str, topic: str, detail: str,
                     event: int | None = None) -> None:
        """An answer of ``key`` on ``topic`` cannot be right (a detected fault): hold the
        graph and re-run, as after a lost node that came back. ``event``: the event the
        answer is of (a check of an answer that came after the BS went on), else this one."""
        if not self.running or self.held:
            return
        peer = self.peers[key]
        peer.cause = f"answered inconsistently on {topic}"
        self._hold_now(peer, time.monotonic(), "inconsistent")
        run, attempt, _, _, t = self.bs._index
        index = self.bs._index if event is None else (
            run, attempt, event // self.bs.scenario.events_per_frame, event, t)
        self.detected.append(("inconsistent", key, topic, self.where(index)))
        self.bs.get_logger().error(
            f"{self.where(index)}: inconsistent answer of {peer.name}{self._node_names(topic)} on "
            f"{topic}: {detail}. A detected fault: the BS holds the graph and re-runs run "
            f"{self.bs._index[0]} from its first event.")

    def tick(self) -> None:
        if not self.running:
            return
        now = time.monotonic()
        if now - self._last_tick > _TICK_GAP_S:
            # The BS itself did not run (stopped, or starved): the graph was not silent to it,
            # and the heartbeats it did not take are no node's fault.
            self._progress_at += now - self._last_tick
            for peer in self.peers.values():
                peer.beat_at = max(peer.beat_at, now - ASSERT_GRACE_S)
        self._last_tick = now
        self._look(now)
        if self.held:
            self._tick_held(now)
            return
        bs = self.bs
        reason = bs.confirming
        if reason is not None and (bs.stop_requested or not bs.recorder_watched()):
            bs._end_run(reason, recorded=True)   # stopped: the run ends as it is
            return
        if bs.settling is not None and bs.stop_requested:
            bs._end_run(bs.settling, checked=True)   # stopped: the run ends as it is
            return
        snap = (bs._index, bs._waiting, len(bs.statuses), reason, bs.unconfirmed())
        held_by_pacer = bool(getattr(bs._pacer, "held", getattr(bs._pacer, "_held", False)))
        if snap != self._snapshot or held_by_pacer:
            if self._stall_logged and snap != self._snapshot:
                bs.get_logger().warning(
                    f"{self.where()}: answered after {now - self._progress_at:.1f} s; the run "
                    "goes on")
            self._snapshot, self._progress_at, self._stall_logged = snap, now, False
        else:
            stalled = now - self._progress_at
            if stalled > self.response_timeout and not self._stall_logged:
                self._stall_logged = True
                key, topic = self.awaited()
                bs.get_logger().error(
                    f"{self.where()}: no answer on {topic} from {key}{self._node_names(topic)} "
                    f"for {stalled:.1f} s (response_timeout {self.response_timeout:g} s)")
            if stalled > self.response_timeout + self.rejoin_timeout:
                key, topic = self.awaited()
                quiet = self.peers.get(key.split(", ")[0])
                if quiet is not None and quiet.alive and bs._attempts < bs.max_attempts:
                    self.stalled(quiet, topic, stalled)
                    return
                self.give_up(key, topic, stalled,
                             f"{key} did not answer on {topic} for {stalled:.1f} s")
                return

    def stalled(self, peer: Peer, topic: str, waited: float) -> None:
        """``peer`` is alive (its heartbeats come) but has not answered on ``topic`` for
        ``waited`` s: a record lost on the way, or a node stuck. A detected fault: hold the
        graph and re-run, as after a lost node that came back (the re-run's first record
        rebuilds every node's state from the seed)."""
        peer.cause = f"is alive but did not answer on {topic} for {waited:.1f} s"
        self._hold_now(peer, time.monotonic(), "stalled")
        self.detected.append(("stalled", peer.key, topic, self.where()))
        self.bs.get_logger().error(
            f"{self.where()}: {peer.name}{self._node_names(topic)} {peer.cause} (a record "
            f"lost, or the node stuck). A detected fault: the BS holds the graph and re-runs "
            f"run {self.bs._index[0]} from its first event.")

    # -- recovery ------------------------------------------------------------------------------
    def _tick_held(self, now: float) -> None:
        assert self._hold is not None
        peer, since, index = self._hold
        bs = self.bs
        if bs.stop_requested:   # Ctrl-C while held: the run ends interrupted, as otherwise
            self.stop()
            bs._end_run("interrupted")
            return
        nodes_back = all(p.alive for p in self.peers.values()
                         if p.seen or p.key != "recorder")
        # No quiet time, no settling: the re-run's attempt fences off whatever the aborted
        # one still sends (unvail_ros.attempts), so it is right however soon it starts.
        if nodes_back and not bs.missing_matches():
            if bs._attempts >= bs.max_attempts:
                self.give_up(peer.key, peer.topic, now - since,
                             f"{peer.name} {peer.cause}; run {index[0]} had "
                             f"{bs._attempts} attempts (max_attempts = {bs.max_attempts})",
                             index=index,
                             reason="node_lost" if self._kind == "stalled" else self._kind)
                return
            lost = [p.name for p in self.peers.values() if p.lost_at is not None]
            for p in self.peers.values():
                p.lost_at, p.cause = None, ""
            self.held, self._hold = False, None
            self._snapshot, self._progress_at, self._stall_logged = (), now, False
            what = (f"{', '.join(lost) or peer.name} back after {now - since:.1f} s"
                    if self._kind == "node_lost" else f"held {now - since:.1f} s")
            bs.get_logger().warning(
                f"{what}; re-running run {index[0]} from its first event as attempt "
                f"{bs._attempts + 1}")
            bs._rerun()
            return
        if now - since > self.rejoin_timeout:
            waiting = [p.key for p in self.peers.values()
                       if p.lost_at is not None or (not p.alive and
                       (p.seen or p.key != "recorder"))]
            key = ", ".join(waiting) or peer.key
            self.give_up(key, peer.topic, now - since,
                         f"{peer.name} {peer.cause} and did not come back within "
                         f"rejoin_timeout = {self.rejoin_timeout:g} s", index=index)

    def give_up(self, key: str, topic: str, waited: float, message: str, *,
                index: tuple[int, int, int, int, float] | None = None,
                reason: str = "node_lost") -> None:
        """Stop the emulation: the current run ends ``reason`` (``node_lost``: exit
        ``EXIT_NODE_LOST``; ``inconsistent``: ``EXIT_INCONSISTENT``)."""
        run, _, frame, event, _ = index if index is not None else self.bs._index
        code = EXIT_INCONSISTENT if reason == "inconsistent" else EXIT_NODE_LOST
        self.failure = Failure(reason=reason, node=key, topic=topic, run=run, frame=frame,
                               event=event, waited=round(waited, 3), message=message)
        self.bs.get_logger().error(
            f"run {run} frame {frame} event {event}: {message}; giving up (exit code "
            f"{code}); frames.csv keeps every finished frame, summary.json names the failure")
        self.stop()
        self.bs._lose_run(reason, code)
