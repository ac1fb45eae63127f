"""Hosts on one machine (unvail.system.netns): DDS between network namespaces crosses their
link and nothing else, a cut link stops it and its restore brings it back, and nothing is left
behind, also after an error or when the process that made the namespaces is killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from typing import Any

import pytest

from unvail.system import netns

pytestmark = [pytest.mark.ros,
              pytest.mark.skipif(netns.available() is not None,
                                 reason=f"network namespaces: {netns.available()}")]

TALKER = r"""
import sys, threading, rclpy
from rclpy.node import Node
from std_msgs.msg import Int32
rclpy.init()
node = Node("talker")
pub = node.create_publisher(Int32, "/count", 10)
def commands():   # a number on stdin: publish it, then say so
    for line in sys.stdin:
        pub.publish(Int32(data=int(line))); print(f"sent {int(line)}", flush=True)
threading.Thread(target=commands, daemon=True).start()
rclpy.spin(node)
"""
LISTENER = r"""
import rclpy
from rclpy.node import Node
from std_msgs.msg import Int32
rclpy.init()
node = Node("listener")
node.create_subscription(Int32, "/count", lambda m: print(f"got {m.data}", flush=True), 10)
rclpy.spin(node)
"""


class Lines:
    """A process's stdout, line by line: the numbers of its ``sent N`` / ``got N`` lines."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc, self.numbers = proc, []   # type: ignore[var-annotated]
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            parts = line.split()
            if len(parts) == 2 and parts[1].isdigit():
                self.numbers.append(int(parts[1]))

    def last(self) -> int:
        return self.numbers[-1] if self.numbers else -1


def _wait(what: str, done: Any, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def test_dds_between_namespaces_crosses_the_link_and_stops_when_it_is_cut(
        ros_domain_id: int) -> None:
    env = {**os.environ, "ROS_DOMAIN_ID": str(ros_domain_id)}
    with netns.Testbed(["a", "b"]) as bed:
        assert {h.address for h in bed.hosts.values()} <= {
            f"198.18.{os.getpid() % 256}.{i}" for i in (1, 2)}
        talker = Lines(bed.popen("a", [sys.executable, "-c", TALKER], env=env,
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True))
        listener = Lines(bed.popen("b", [sys.executable, "-c", LISTENER], env=env,
                                   stdout=subprocess.PIPE, text=True))

        def send(n: int) -> None:
            assert talker.proc.stdin is not None
            talker.proc.stdin.write(f"{n}\n")
            talker.proc.stdin.flush()

        def heard(at_least: int) -> bool:
            send(at_least + len(talker.numbers))   # again until one arrives (discovery)
            return any(x >= at_least for x in listener.numbers)
        # GIVEN the listener on host b hears the talker on host a
        _wait("the first message across the link", lambda: heard(0))
        # WHEN a's link is cut and the talker sends 1000..1024, THEN none arrives while it
        # is cut (a link that is down delivers nothing, at any moment)
        bed.cut("a")
        for n in range(1000, 1025):
            send(n)
        _wait("1000..1024 sent", lambda: talker.last() >= 1024)
        assert not [x for x in listener.numbers if x >= 1000], "heard over a cut link"
        # WHEN it is back, THEN messages arrive again
        bed.restore("a")
        _wait("a message after the restore", lambda: heard(2000))
        procs = list(bed._procs)
    # AND nothing is left: processes, namespaces, links, the bridge
    assert all(p.poll() is not None for p in procs)
    assert netns.leftovers() == []


def test_nothing_is_left_after_an_error_or_a_killed_owner() -> None:
    # an error inside the block
    with pytest.raises(RuntimeError, match="boom"), netns.Testbed(["x"]):
        assert netns.leftovers() != []
        raise RuntimeError("boom")
    assert netns.leftovers() == []
    # a process that made a testbed and was killed with SIGKILL: its names are removed by
    # the next testbed (remove_stale)
    child = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from unvail.system import netns; "
         "bed = netns.Testbed(['y', 'z']); print('ready', flush=True); time.sleep(600)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
        names = [n for n in _all_names() if f"{netns.PREFIX}{child.pid}" in n
                 or n == f"{netns.PREFIX}b{child.pid}"]
        assert len(names) >= 5   # 2 namespaces, 2 veths, the bridge
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
        removed = netns.remove_stale()
        # (a namespace's deletion takes its veth pair with it)
        assert {n for n in names if "v" not in n[len(netns.PREFIX):]} <= set(removed)
        assert not set(names) & set(_all_names())
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        netns.remove_stale()


def _all_names() -> list[str]:
    ns = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    links = subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True).stdout
    return ([ln.split()[0] for ln in ns.splitlines() if ln.split()]
            + [ln.split(":")[1].strip().split("@")[0] for ln in links.splitlines()
               if len(ln.split(":")) > 1])


def test_a_testbed_refuses_what_it_cannot_make() -> None:
    from unvail.system.errors import LaunchError

    with pytest.raises(LaunchError, match=r"give 1\.\.250 distinct names"):
        netns.Testbed(["a", "a"])
    with pytest.raises(LaunchError, match=r"subnet 300 is invalid: allowed 0\.\.255"):
        netns.Testbed(["a"], subnet=300)
    assert netns.leftovers() == []
