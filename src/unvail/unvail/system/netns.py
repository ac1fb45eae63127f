"""Hosts on one machine: Linux network namespaces on a bridge of their own (issue 17).

A ``Testbed`` makes one network namespace per host, each with a veth link to a bridge in the
root namespace and an address from the benchmark range 198.18.0.0/15 (RFC 2544: never routed,
never anyone's network), nothing else. As far as DDS is concerned the namespaces are separate
hosts: each has its own interfaces, UDP ports and multicast, and Fast DDS sends everything over
the link (run the processes with ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``: ``/dev/shm`` is shared by
every namespace, so shared memory would reach across the "hosts").

``cut(host)`` takes a host's link down (nothing goes in or out), ``restore(host)`` brings it
back. Everything made is removed on ``close()`` (or leaving the ``with`` block), also after an
error: the processes started in the namespaces are killed, then the namespaces, links and the
bridge are deleted. Names carry the creating process's pid (``unv<pid>h<i>``, ``unvb<pid>``),
so ``remove_stale()`` can remove what a killed process left. Needs root and ``ip``
(iproute2); ``available()`` says why not.

    with Testbed(["ues", "uav", "bs"]) as bed:
        p = bed.popen("uav", ["ros2", "run", "unvail_uav", "uav_node", ...], env=env)
        bed.cut("uav"); ...; bed.restore("uav")
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .errors import LaunchError

__all__ = ["Testbed", "Host", "available", "remove_stale", "leftovers", "PREFIX", "UDP_ONLY"]

#: The prefix of every namespace, link and bridge a ``Testbed`` makes.
PREFIX = "unv"
#: The environment for processes on different "hosts": no shared memory between them.
UDP_ONLY = {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}


def available() -> str | None:
    """``None`` if namespaces can be made here, else why not (for a test's skip reason)."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2) on this machine"
    if os.geteuid() != 0:
        return "network namespaces need root (this process is not)"
    return None


def _ip(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess[str]:
    cmd = ["ip", *(["-n", ns] if ns else []), *args]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=30)
    if check and done.returncode != 0:
        raise LaunchError(f"`{' '.join(cmd)}` failed: {done.stderr.strip() or done.returncode}")
    return done


@dataclass(frozen=True)
class Host:
    """One "host": its namespace, its address, and its link's end in the root namespace."""

    name: str
    netns: str
    address: str
    veth: str


_OURS = re.compile(rf"{PREFIX}b?(\d+)(?:[hv]\d+)?")


def _owner_alive(name: str) -> bool:
    m = _OURS.fullmatch(name)
    if m is None:
        return True   # not one of ours: never touched
    try:
        os.kill(int(m[1]), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale() -> list[str]:
    """Remove the namespaces, links and bridges of testbeds whose process is gone; returns
    their names."""
    if available() is not None:
        return []
    removed = []
    for line in _ip("netns", "list", check=False).stdout.splitlines():
        ns = line.split()[0] if line.split() else ""
        if ns.startswith(PREFIX) and not _owner_alive(ns):
            _kill_in(ns)
            _ip("netns", "delete", ns, check=False)
            removed.append(ns)
    for line in _ip("-o", "link", "show", check=False).stdout.splitlines():
        parts = line.split(":")
        if len(parts) > 1:
            link = parts[1].strip().split("@")[0]
            if link.startswith(PREFIX) and not _owner_alive(link):
                _ip("link", "delete", link, check=False)
                removed.append(link)
    return removed


def _kill_in(ns: str) -> None:
    """SIGKILL every process in namespace ``ns``."""
    pids = _ip("netns", "pids", ns, check=False).stdout.split()
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, ValueError):
            os.kill(int(pid), signal.SIGKILL)


class Testbed:
    """Network namespaces ``names`` on a bridge of their own (module docstring). ``subnet``:
    the third octet of their addresses, 198.18.``subnet``.0/24 (hosts .1, .2, ...)."""

    def __init__(self, names: Sequence[str], *, subnet: int | None = None) -> None:
        why = available()
        if why is not None:
            raise LaunchError(f"cannot make network namespaces: {why}")
        if not names or len(set(names)) != len(names) or len(names) > 250:
            raise LaunchError(f"hosts {list(names)!r}: give 1..250 distinct names")
        pid = os.getpid()
        third = subnet if subnet is not None else pid % 256
        if not 0 <= third <= 255:
            raise LaunchError(f"subnet {third} is invalid: allowed 0..255 (198.18.N.0/24)")
        self.bridge = f"{PREFIX}b{pid}"
        self.hosts = {n: Host(n, f"{PREFIX}{pid}h{i}", f"198.18.{third}.{i + 1}",
                              f"{PREFIX}{pid}v{i}") for i, n in enumerate(names)}
        self._procs: list[subprocess.Popen[Any]] = []
        self._made: list[tuple[str, str]] = []   # ("netns" | "link", name), in order
        try:
            self._make()
        except BaseException:
            self.close()
            raise

    def _make(self) -> None:
        remove_stale()
        _ip("link", "add", self.bridge, "type", "bridge")
        self._made.append(("link", self.bridge))
        _ip("link", "set", self.bridge, "up")
        for h in self.hosts.values():
            _ip("netns", "add", h.netns)
            self._made.append(("netns", h.netns))
            _ip("link", "add", h.veth, "type", "veth", "peer", "name", "eth0", "netns",
                h.netns)
            self._made.append(("link", h.veth))
            _ip("link", "set", h.veth, "master", self.bridge, "up")
            _ip("link", "set", "lo", "up", ns=h.netns)
            _ip("addr", "add", f"{h.address}/24", "dev", "eth0", ns=h.netns)
            _ip("link", "set", "eth0", "up", "multicast", "on", ns=h.netns)
            # multicast (DDS discovery) and everything else out of the one link
            _ip("route", "add", "default", "dev", "eth0", ns=h.netns)

    # -- processes -------------------------------------------------------------------------
    def command(self, host: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside ``host``'s namespace."""
        return ["ip", "netns", "exec", self.hosts[host].netns, *argv]

    def popen(self, host: str, argv: Sequence[str], *, env: Mapping[str, str] | None = None,
              **kwargs: Any) -> subprocess.Popen[Any]:
        """Start ``argv`` on ``host`` (with ``UDP_ONLY`` over ``env``); killed on close."""
        full = {**(env if env is not None else os.environ), **UDP_ONLY}
        proc = subprocess.Popen(self.command(host, argv), env=full, **kwargs)
        self._procs.append(proc)
        return proc

    # -- the links -------------------------------------------------------------------------
    def cut(self, host: str) -> None:
        """Take ``host``'s link down: nothing goes in or out until ``restore``."""
        _ip("link", "set", self.hosts[host].veth, "down")

    def restore(self, host: str) -> None:
        _ip("link", "set", self.hosts[host].veth, "up")

    def delay(self, host: str, ms: float) -> None:
        """Delay every packet to ``host`` by ``ms`` milliseconds (``tc`` netem on its link's
        bridge side; 0: none). With every host delayed, each message between two hosts
        takes ``ms`` one way. Goes with the link when the testbed closes."""
        if not (ms >= 0 and ms < 10_000):
            raise LaunchError(f"delay {ms} ms is invalid: allowed 0..10000")
        veth = self.hosts[host].veth
        if ms == 0:
            subprocess.run(["tc", "qdisc", "del", "dev", veth, "root"], capture_output=True,
                           check=False)
            return
        done = subprocess.run(["tc", "qdisc", "replace", "dev", veth, "root", "netem",
                               "delay", f"{ms}ms", "limit", "100000"], capture_output=True,
                              text=True, check=False)
        if done.returncode != 0:
            raise LaunchError(f"tc netem on {veth} failed: {done.stderr.strip()} (needs root "
                              "and the sch_netem kernel module)")

    # -- the end ---------------------------------------------------------------------------
    def close(self) -> None:
        """Kill what runs in the namespaces, delete the namespaces, links and bridge."""
        for proc in self._procs:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=10)
        for kind, name in reversed(self._made):
            if kind == "netns":
                _kill_in(name)
                _ip("netns", "delete", name, check=False)
            else:
                _ip("link", "delete", name, check=False)
        self._made.clear()

    def __enter__(self) -> Testbed:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def leftovers() -> list[str]:
    """This process's namespaces and links still present (empty after ``close``)."""
    mine = f"{PREFIX}{os.getpid()}"
    names = [ln.split()[0] for ln in _ip("netns", "list", check=False).stdout.splitlines()
             if ln.split()]
    links = [ln.split(":")[1].strip().split("@")[0]
             for ln in _ip("-o", "link", "show", check=False).stdout.splitlines()
             if len(ln.split(":")) > 1]
    return [n for n in [*names, *links] if n.startswith(mine) or n == f"{PREFIX}b{os.getpid()}"]
