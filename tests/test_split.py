"""Part of the graph on this host (``unvail launch --nodes``): which nodes start, what the BS
is told, the discovery settings, and what is refused before any node starts. The launches
themselves, on network namespaces, are in tests/test_hosts.py."""

from __future__ import annotations

from pathlib import Path

import pytest

from unvail.system.dds import UDP_LOOPBACK_PROFILE, choose_discovery, choose_transport
from unvail.system.errors import LaunchError
from unvail.system.launch import LaunchOptions, launch, node_commands
from unvail.system.node_commands import check_split, expand_nodes, nodes_here
from unvail_model import scenario_from_file

EXES = {name: Path(f"/x/{name}") for name in ("ue_node", "uav_node", "bs_node",
                                              "recorder_node", "foxglove_node")}


def test_the_node_names_are_checked_against_the_graph() -> None:
    assert expand_nodes("uav", 5) == ("uav",)
    # in the graph's order, without repeats; ues: every UE
    assert expand_nodes("bs, ue_1,ue_0,ue_1", 5) == ("ue_0", "ue_1", "bs")
    assert expand_nodes(["ues", "recorder"], 3) == ("ue_0", "ue_1", "ue_2", "recorder")
    with pytest.raises(LaunchError, match=r"'ue_5' is not a node of this graph; its nodes "
                                          r"are ue_0..ue_4 \(ues: every UE\), uav, bs"):
        expand_nodes("ue_5,uav", 5)
    with pytest.raises(LaunchError, match="names no node"):
        expand_nodes(" , ", 5)


def test_only_this_hosts_nodes_start_and_the_bs_knows_of_a_remote_recorder(
        tiny_config: Path, tmp_path: Path) -> None:
    scenario = scenario_from_file(tiny_config)
    n = scenario.ue_count

    def commands(**kw: object) -> dict[str, list[str]]:
        options = LaunchOptions(config=tiny_config, out=tmp_path / "out", **kw)  # type: ignore[arg-type]
        if options.nodes is not None:
            options.nodes = expand_nodes(options.nodes, n)
        check_split(options)
        return node_commands(options, scenario, EXES)

    # GIVEN the whole graph: every node, the recorder with a bag
    whole = commands(bag=tmp_path / "bag")
    assert set(whole) == {*(f"ue_{i}" for i in range(n)), "uav", "bs", "recorder"}
    # WHEN only the UAV is started here
    assert set(commands(nodes=("uav",))) == {"uav"}
    # WHEN the UEs and the BS are, and --bag: the recorder starts here too, the BS waits for it
    pc = commands(nodes=("ues", "bs"), bag=tmp_path / "bag")
    assert set(pc) == {*(f"ue_{i}" for i in range(n)), "bs", "recorder"}
    assert "extra_subscribers:=1" in pc["bs"]
    # WHEN the recorder records on another host: the BS is told, and waits for it
    alone = commands(nodes=("bs",), recorder_elsewhere=True)
    assert set(alone) == {"bs"} and "extra_subscribers:=1" in alone["bs"]
    assert "extra_subscribers:=0" in commands(nodes=("bs",))["bs"]
    # AND the BS waits for one other host's session watcher when part of the graph is
    # elsewhere (the two-host case), for --other-hosts N of them, and for none for the whole
    # graph here or when the other hosts run ros2 run (--other-hosts 0)
    assert "session_watchers:=1" in pc["bs"] and "session_watchers:=1" in alone["bs"]
    assert not any("session_watchers" in a for a in whole["bs"])
    assert "session_watchers:=2" in commands(nodes=("bs",), other_hosts=2)["bs"]
    assert not any("session_watchers" in a
                   for a in commands(nodes=("bs",), other_hosts=0)["bs"])
    # AND a viewer starts wherever it is asked for
    assert set(commands(nodes=("uav",), foxglove=8765)) == {"uav", "foxglove"}
    assert nodes_here(LaunchOptions(config=tiny_config, out=tmp_path)) is None


@pytest.mark.parametrize("kw, match", [
    ({"nodes": ("recorder",)}, r"names the recorder: give its bag with --bag"),
    ({"nodes": ("uav",), "real_time_factor": 10.0},
     r"--real-time-factor: the BS's, and this host does not start it"),
    ({"nodes": ("uav",), "bs_parameters": {"resume": "true", "rejoin_timeout": "5"}},
     r"--resume, --rejoin-timeout: the BS's"),
    ({"nodes": ("ue_0",), "start_paused": True}, r"--start-paused: the BS's"),
    ({"nodes": ("uav",), "recorder_elsewhere": True}, r"--recorder-elsewhere: the BS's"),
    ({"recorder_elsewhere": True}, r"--recorder-elsewhere is for a host that starts part"),
    ({"nodes": ("uav",), "other_hosts": 1}, r"--other-hosts: the BS's"),
    ({"other_hosts": 2}, r"--other-hosts is for the BS's host when it starts part"),
    ({"nodes": ("bs",), "other_hosts": -1}, r"--other-hosts -1: give the number of other"),
    ({"nodes": ("bs", "recorder"), "bag": Path("b"), "recorder_elsewhere": True},
     r"one recorder records the graph"),
])
def test_what_cannot_be_right_on_a_split_host_is_refused(tiny_config: Path, tmp_path: Path,
                                                         kw: dict[str, object],
                                                         match: str) -> None:
    with pytest.raises(LaunchError, match=match):
        check_split(LaunchOptions(config=tiny_config, out=tmp_path, **kw))  # type: ignore[arg-type]


def test_part_of_the_graph_needs_a_domain_shared_by_the_hosts(
        tiny_config: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # GIVEN no --domain-id and no ROS_DOMAIN_ID: a free domain of this host would be another
    # host's free domain by chance only
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    out = tmp_path / "out"
    with pytest.raises(LaunchError, match=r"--nodes: the hosts must share a ROS domain; give "
                                          r"the same --domain-id N on every host"):
        launch(LaunchOptions(config=tiny_config, out=out, nodes=("uav",)), log=lambda _: None)
    # THEN nothing was started or written
    assert not out.exists()


def test_the_discovery_settings_follow_the_flags_then_the_environment() -> None:
    # the whole graph here: LOCALHOST, isolated; an environment's static peers dropped
    env, phrase = choose_discovery(None, None, {"ROS_STATIC_PEERS": "10.0.0.2"},
                                   whole_graph=True)
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": None}
    assert phrase == "LOCALHOST discovery (the whole graph here)"
    # part of it: SUBNET, the environment's static peers kept
    env, phrase = choose_discovery(None, None, {"ROS_STATIC_PEERS": "10.0.0.2"},
                                   whole_graph=False)
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": "10.0.0.2"}
    assert "static peers 10.0.0.2" in phrase
    # a range set in the environment is used; the flags win over it
    env, phrase = choose_discovery(None, None, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "subnet"},
                                   whole_graph=True)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET" and "environment" in phrase
    env, _ = choose_discovery("localhost", "10.0.0.2, 10.0.0.3",
                              {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, whole_graph=False)
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                   "ROS_STATIC_PEERS": "10.0.0.2;10.0.0.3"}
    with pytest.raises(LaunchError, match=r"--discovery-range 'LAN' is invalid: allowed "
                                          r"localhost, subnet, system_default"):
        choose_discovery("lan", None, {}, whole_graph=False)
    with pytest.raises(LaunchError, match=r"ROS_AUTOMATIC_DISCOVERY_RANGE in the environment"):
        choose_discovery(None, None, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "x"}, whole_graph=True)
    # OFF: no node process would find another; refused with the fix
    with pytest.raises(LaunchError, match=r"ROS_AUTOMATIC_DISCOVERY_RANGE=OFF in the "
                                          r"environment: with discovery off no node process "
                                          r"finds another; give --discovery-range localhost"):
        choose_discovery(None, None, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}, whole_graph=True)
    with pytest.raises(LaunchError, match="--discovery-range off: with discovery off"):
        choose_discovery("off", None, {}, whole_graph=False)
    with pytest.raises(LaunchError, match="--static-peers names no address"):
        choose_discovery(None, " ; ", {}, whole_graph=False)


def test_the_bs_waits_for_the_session_watchers_of_the_other_hosts(context: object) -> None:
    """A host without the BS learns the session's end from ``/bs/session_end``; a BS that
    ended before that host's watcher matched it would leave the host running, so the BS's
    ready wait counts the watchers (``session_watchers``, from ``--other-hosts``)."""
    import time

    from std_msgs.msg import Int32

    from unvail.runs.runner import _parameters
    from unvail_bs.bs_node import BsNode
    from unvail_model import PAPER
    from unvail_ros import topics
    from unvail_ros.qos import SESSION_END_QOS

    # GIVEN a BS told of one other host
    bs = BsNode(context=context, parameter_overrides=_parameters(PAPER, session_watchers=1))
    try:
        # THEN before any watcher is matched, its ready wait names what it waits for
        assert bs.session_end.missing() == [
            "/bs/session_end: 0 of 1 session watcher(s) matched (one per other host that runs "
            "unvail launch --nodes: --other-hosts)"]
        assert any("session watcher" in line for line in bs.missing_matches())
        # WHEN a watcher subscribes: that line goes (an event, with a deadline)
        bs.create_subscription(Int32, topics.SESSION_END, lambda _m: None, SESSION_END_QOS)
        deadline = time.monotonic() + 10
        while bs.session_end.missing() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert bs.session_end.missing() == []
        assert not any("session watcher" in line for line in bs.missing_matches())
    finally:
        bs.destroy_node()


def test_the_transport_settings_follow_the_flag_then_the_environment(tmp_path: Path) -> None:
    here = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": None}
    profile = tmp_path / "out" / "fastdds_profile.xml"
    # the default, the whole graph here: UDP on the loopback, by a profile the range keeps
    env, phrase = choose_transport(None, here, {}, profile)
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(profile)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"   # LOCALHOST would add shm
    assert env["FASTDDS_BUILTIN_TRANSPORTS"] is None
    assert profile.read_text() == UDP_LOOPBACK_PROFILE
    assert "<useBuiltinTransports>false</useBuiltinTransports>" in UDP_LOOPBACK_PROFILE
    assert "UDP on the loopback only" in phrase
    # part of the graph here (other hosts): UDP on every interface
    env, phrase = choose_transport("udp", {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, {},
                                   tmp_path / "unused.xml")
    assert env["FASTDDS_BUILTIN_TRANSPORTS"] == "UDPv4"
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE" not in env and not (tmp_path / "unused.xml").exists()
    # shm: Fast DDS's defaults, whatever the environment set
    env, phrase = choose_transport("shm", here, {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"},
                                   profile)
    assert env == {"FASTRTPS_DEFAULT_PROFILES_FILE": None, "FASTDDS_DEFAULT_PROFILES_FILE": None,
                   "FASTDDS_BUILTIN_TRANSPORTS": None}
    # no flag and an environment that chose: kept as it is
    env, phrase = choose_transport(None, here, {"FASTRTPS_DEFAULT_PROFILES_FILE": "/my.xml"},
                                   profile)
    assert env == {} and "FASTRTPS_DEFAULT_PROFILES_FILE" in phrase
    with pytest.raises(LaunchError, match=r"--transport 'tcp' is invalid: allowed udp, shm"):
        choose_transport("tcp", here, {}, profile)
