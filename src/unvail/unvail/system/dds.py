"""DDS hygiene for processes started on one host: a ``ROS_DOMAIN_ID`` no process uses, and the
Fast DDS shared-memory files (``/dev/shm/fastrtps_*``) that killed nodes leave behind.

``fastdds shm clean`` is not enough: Fast DDS leaves port files without their lock file even on
a clean exit, and the tool keeps those. A file is removed here only when no live process maps
or locks it.
"""

from __future__ import annotations

import contextlib
import os
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from .errors import LaunchError

__all__ = [
    "choose_domain_id", "choose_discovery", "choose_transport", "DISCOVERY_RANGES", "TRANSPORTS",
    "UDP_LOOPBACK_PROFILE", "TRANSPORT_VARIABLES", "apply_settings", "free_domain_id",
    "domain_in_use", "shm_files", "shm_files_of", "shm_leftovers", "clean_shm", "ShmCleanup",
]

#: Fast DDS: ports of domain d are 7400 + 250 d + offset, offset < 250 (RTPS well-known ports).
_PORT_BASE, _DOMAIN_GAIN = 7400, 250
#: Domains a free one is drawn from (ROS 2 advises 0..101; 0 is everyone's default).
_FREE_DOMAINS = range(1, 102)
_SHM_DIR = Path("/dev/shm")


def _bound_udp_ports() -> set[int]:
    ports: set[int] = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        with contextlib.suppress(OSError):
            for line in Path(table).read_text().splitlines()[1:]:
                local = line.split()[1]
                ports.add(int(local.rsplit(":", 1)[1], 16))
    return ports


def domain_in_use(domain_id: int, ports: set[int] | None = None) -> bool:
    """Whether a DDS participant on this host has a UDP port of ``domain_id`` open."""
    first = _PORT_BASE + _DOMAIN_GAIN * domain_id
    bound = _bound_udp_ports() if ports is None else ports
    return any(first <= p < first + _DOMAIN_GAIN for p in bound)


def choose_domain_id(asked: int | None, environ: Mapping[str, str]) -> tuple[int, str]:
    """The nodes' ``ROS_DOMAIN_ID`` and where it came from, as ROS tools do: ``--domain-id``
    first, then a ``ROS_DOMAIN_ID`` set in the environment (a user who set one means it: other
    nodes, another host's, are on it), else one no process on this host uses."""
    if asked is not None:
        if not 0 <= asked <= 232:
            raise LaunchError(f"--domain-id {asked} is invalid: allowed 0..232")
        return asked, "--domain-id"
    text = environ.get("ROS_DOMAIN_ID", "").strip()
    if text:
        try:
            value = int(text)
        except ValueError:
            value = -1
        if not 0 <= value <= 232:
            raise LaunchError(f"ROS_DOMAIN_ID={text!r} in the environment is invalid: allowed "
                              "0..232; fix it, unset it (a free one is chosen), or give "
                              "--domain-id")
        return value, "ROS_DOMAIN_ID of the environment"
    return free_domain_id(), "a domain no process on this host uses"


#: The values of ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (ROS 2 Iron and later). ``OFF`` is refused
#: for a launch: no node process would find another.
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "OFF", "SYSTEM_DEFAULT")


def choose_discovery(asked_range: str | None, asked_peers: str | None,
                     environ: Mapping[str, str], *, whole_graph: bool
                     ) -> tuple[dict[str, str | None], str]:
    """The nodes' discovery settings and a phrase saying what they are: a mapping of
    ``ROS_AUTOMATIC_DISCOVERY_RANGE`` and ``ROS_STATIC_PEERS`` to their values (None: unset).

    The range: ``--discovery-range``, else the environment's, else ``LOCALHOST`` for the
    whole graph on this host (isolated from every other host) and ``SUBNET`` for part of it
    (the other hosts must be found). The static peers: ``--static-peers``, else the
    environment's, except with the whole graph's default LOCALHOST (which they would break)."""
    source = "--discovery-range"
    value = asked_range
    if value is None:
        value, source = environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip() or None, \
            "the environment's"
    if value is None:
        value, source = ("LOCALHOST", "the whole graph here") if whole_graph else \
            ("SUBNET", "part of the graph here")
    value = value.upper()
    if value not in DISCOVERY_RANGES:
        where = "--discovery-range" if asked_range is not None else \
            "ROS_AUTOMATIC_DISCOVERY_RANGE in the environment"
        raise LaunchError(f"{where} {value!r} is invalid: allowed "
                          f"{', '.join(r.lower() for r in DISCOVERY_RANGES if r != 'OFF')}")
    if value == "OFF":
        where = "--discovery-range off" if asked_range is not None else \
            "ROS_AUTOMATIC_DISCOVERY_RANGE=OFF in the environment"
        raise LaunchError(f"{where}: with discovery off no node process finds another; give "
                          "--discovery-range localhost (this host) or subnet (other hosts too)"
                          + ("" if asked_range is not None else ", or unset it"))
    peers = asked_peers
    if peers is None and source != "the whole graph here":
        peers = environ.get("ROS_STATIC_PEERS", "").strip() or None
    if peers is not None:
        peers = ";".join(p.strip() for p in peers.replace(",", ";").split(";") if p.strip())
        if not peers:
            raise LaunchError("--static-peers names no address: give the other hosts' "
                              "addresses, for example --static-peers 192.168.1.20,192.168.1.21")
    phrase = f"{value} discovery ({source})" + (f", static peers {peers}" if peers else "")
    return {"ROS_AUTOMATIC_DISCOVERY_RANGE": value, "ROS_STATIC_PEERS": peers}, phrase


def free_domain_id(rng: random.Random | None = None) -> int:
    """A domain id in 1..101 that no process on this host uses (scanned from a random start,
    so two launches at once rarely pick the same)."""
    ports = _bound_udp_ports()
    ids = list(_FREE_DOMAINS)
    start = (rng or random.Random()).randrange(len(ids))
    for domain_id in ids[start:] + ids[:start]:
        if not domain_in_use(domain_id, ports):
            return domain_id
    raise LaunchError(f"every ROS domain id in {ids[0]}..{ids[-1]} is in use on this host; "
                      "give one with --domain-id")


# -- Fast DDS shared memory -----------------------------------------------------------------------

def shm_files(directory: Path = _SHM_DIR) -> set[str]:
    """Names of the Fast DDS shared-memory files in ``directory``."""
    try:
        return {n for n in os.listdir(directory) if "fastrtps_" in n}
    except OSError:
        return set()


def _locked(path: Path) -> bool:
    import fcntl

    try:
        with open(path, "ab") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                return True
            fcntl.flock(f, fcntl.LOCK_UN)
            return False
    except OSError:
        return True  # cannot tell: keep it


def _mapped(directory: Path, pids: Sequence[int] | None = None) -> set[str]:
    """Names of files in ``directory`` that a live process (of ``pids``, default any) has
    mapped (``/proc/<pid>/maps``)."""
    prefix = f"{directory}/"
    out: set[str] = set()
    files = (Path("/proc").glob("[0-9]*/maps") if pids is None
             else [Path(f"/proc/{pid}/maps") for pid in pids])
    for maps in files:
        try:
            text = maps.read_text(errors="replace")
        except OSError:  # gone, or not ours
            continue
        for line in text.splitlines():
            i = line.find(prefix)
            if i >= 0:
                out.add(line[i + len(prefix):].split(" ")[0])
    return out


def shm_files_of(pids: Sequence[int], directory: Path = _SHM_DIR) -> set[str]:
    """The Fast DDS shared-memory files the processes ``pids`` use now (mapped, and the lock
    files beside them)."""
    mapped = {n for n in _mapped(directory, pids) if "fastrtps_" in n}
    return mapped | {f"{n}{s}" for n in mapped for s in ("_el", "_sl")
                     if (directory / f"{n}{s}").exists()}


def _shm_sort(before: set[str], directory: Path,
              among: set[str] | None) -> tuple[list[str], list[str]]:
    """The Fast DDS files created since ``before``, sorted in one look into (not used by any
    live process, used by one: mapped, or a lock file locked)."""
    new = shm_files(directory) - before
    if among is not None:
        new &= among
    if not new:
        return [], []
    mapped = _mapped(directory)
    unused: list[str] = []
    used: list[str] = []
    for name in sorted(new):
        if name in mapped:
            used.append(name)
        elif name.endswith(("_el", "_sl")):
            (used if name[:-3] in mapped or _locked(directory / name) else unused).append(name)
        elif any((directory / f"{name}{s}").exists() and _locked(directory / f"{name}{s}")
                 for s in ("_el", "_sl")):
            used.append(name)
        else:
            unused.append(name)
    return unused, used


def shm_leftovers(before: set[str], directory: Path = _SHM_DIR,
                  among: set[str] | None = None) -> list[str]:
    """Fast DDS shared-memory files created since ``before`` (a ``shm_files`` listing) that
    no live process uses: not mapped by any process, and (a lock file) not locked.

    Fast DDS keeps a segment ``fastrtps_<id>`` and a port ``fastrtps_port<N>`` (with its
    ``sem.fastrtps_port<N>_mutex``) mapped while a participant uses them, and a lock file
    ``<name>_el``/``_sl`` locked. A participant killed with SIGKILL leaves all of them; one
    that exits cleanly still leaves some port files (Fast DDS 2.14 removes only their lock
    file), which ``fastdds shm clean`` does not see because it looks at lock files only.
    Port numbers are few and shared by every domain on the host: a port file the nodes of one
    graph used may also be used by another graph's process, and be left when that one is
    killed. ``among``: consider only these names (e.g. ``shm_files_of`` the nodes of one
    launch).
    """
    return _shm_sort(before, directory, among)[0]


@dataclass(frozen=True)
class ShmCleanup:
    """What ``clean_shm`` did: the files it removed, and the new ones it kept because a live
    process (not one of the caller's, which are gone by then) still used them."""

    removed: tuple[str, ...]
    kept: tuple[str, ...]


def clean_shm(before: set[str], directory: Path = _SHM_DIR) -> ShmCleanup:
    """Remove ``shm_leftovers(before)``; say what was removed and what was kept in use."""
    unused, used = _shm_sort(before, directory, None)
    removed = []
    for name in unused:
        with contextlib.suppress(FileNotFoundError):
            (directory / name).unlink()
            removed.append(name)
    return ShmCleanup(tuple(removed), tuple(used))


# -- the nodes ------------------------------------------------------------------------------------


#: The nodes' Fast DDS transports (``unvail launch --transport``): ``udp`` UDP only (for the
#: whole graph on this host: on the loopback only, ``UDP_LOOPBACK_PROFILE``), ``shm`` Fast DDS's
#: own choice (shared memory between processes of one host, and UDP).
TRANSPORTS = ("udp", "shm")

#: Environment variables by which a user chooses Fast DDS's transports; one set and no
#: ``--transport`` given: the environment's choice is kept.
TRANSPORT_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
                        "FASTDDS_BUILTIN_TRANSPORTS")

#: A Fast DDS profile: UDPv4 on 127.0.0.1 only, discovery by unicast to this host's
#: well-known ports of participants 0..31 (Fast DDS's default, 0..3, leaves the fifth process
#: of a graph unfound by the sixth; measured); no shared memory. rmw_fastrtps's LOCALHOST
#: range adds shared memory itself, so the nodes run it with
#: ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``, which leaves the profile as it is (measured: no
#: ``fastrtps_*`` segment mapped, every socket on 127.0.0.1). Why not shared memory: Fast DDS
#: 2.14's port of a process killed with SIGKILL is taken over by the next process of the same
#: participant id, and writers that had it open can keep writing into the dead one's segment:
#: a respawned node matches every writer and gets nothing from some of them
#: (eProsima/Fast-DDS issues 5053, 5469; docs/faults.md). Over UDP the new process's socket
#: gets what is sent to the port, and reliable retransmission refills what a stopped process's
#: socket could not hold.
UDP_LOOPBACK_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by unvail launch (unvail.system.dds.UDP_LOOPBACK_PROFILE): UDPv4 on 127.0.0.1
     only, no shared memory; use it with ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>unvail_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="unvail_udp_loopback" is_default_profile="true">
      <rtps>
        <userTransports><transport_id>unvail_udp_loopback</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def choose_transport(asked: str | None, discovery: Mapping[str, str | None],
                     environ: Mapping[str, str], profile_path: Path
                     ) -> tuple[dict[str, str | None], str]:
    """The nodes' transport settings (a mapping of environment variables to values, None:
    unset; they override ``discovery``'s) and a phrase saying what they are.

    ``asked``: ``--transport``; None: the environment's when it sets one of Fast DDS's
    transport variables, else ``udp``. ``udp`` with LOCALHOST discovery writes
    ``UDP_LOOPBACK_PROFILE`` to ``profile_path`` (atomically) and runs the nodes with it and
    the SUBNET range (the profile keeps them on the loopback); with another range (other hosts)
    ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``."""
    if asked is None:
        mine = [k for k in TRANSPORT_VARIABLES if environ.get(k, "").strip()]
        if mine:
            return {}, f"transports of the environment's {', '.join(mine)}"
        asked = "udp"
    asked = asked.lower()
    if asked not in TRANSPORTS:
        raise LaunchError(f"--transport {asked!r} is invalid: allowed {', '.join(TRANSPORTS)}")
    unset: dict[str, str | None] = {k: None for k in TRANSPORT_VARIABLES}
    if asked == "shm":
        return unset, "Fast DDS's default transports (shared memory and UDP)"
    if discovery.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        return {**unset, "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}, "UDP only (no shared memory)"
    from unvail_model.output import write_atomic

    profile_path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(profile_path, UDP_LOOPBACK_PROFILE)
    return ({**unset, "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile_path),
             "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": None},
            f"UDP on the loopback only, no shared memory (Fast DDS profile {profile_path})")


def apply_settings(env: dict[str, str], settings: Mapping[str, str | None]) -> dict[str, str]:
    """``env`` with ``settings`` (``choose_discovery``'s, ``choose_transport``'s) applied: a
    value set, None unset. Returns ``env``."""
    for key, value in settings.items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env
