"""The Foxglove live view (unvail.live.foxglove_bridge), read by a client written here from the
Foxglove WebSocket protocol's published specification (not the project's server code): the
advertised channels and schemas, and the forwarded bytes of a subscribed topic equal to what
the graph published."""

from __future__ import annotations

import json
import re
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from unvail_model import PAPER, ExpertPolicy

pytestmark = pytest.mark.ros

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01   # binary opcode: uint8 op, uint32 subscription id, uint64 time, payload
TIME = 0x02           # binary opcode: uint8 op, uint64 timestamp (ns)
CLIENT_MESSAGE_DATA = 0x01   # client binary opcode: uint8 op, uint32 channel id, payload


class Client:
    """A minimal Foxglove WebSocket client: text ops as JSON, binary MessageData frames."""

    def __init__(self, port: int, read: bool = True) -> None:
        import websocket

        # a client that stops reading also asks for a small receive buffer (set before the
        # connection, so the kernel's autotuning cannot grow it)
        options = () if read else ((socket.SOL_SOCKET, socket.SO_RCVBUF, 4096),)
        self.ws = websocket.create_connection(f"ws://127.0.0.1:{port}", timeout=10,
                                              subprotocols=SUBPROTOCOLS, sockopt=options)
        self.channels: dict[str, dict[str, Any]] = {}
        self.data: dict[int, list[bytes]] = {}
        self.server_info: dict[str, Any] | None = None
        self.times: list[int] = []
        self.error: BaseException | None = None
        self.statuses: list[dict[str, Any]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        if read:
            self._thread.start()
        else:   # a client that never reads: take the advertisements, then stop reading
            self._read_until(lambda: bool(self.channels))

    def _read_until(self, done: Any) -> None:
        deadline = time.monotonic() + 30
        while not done():
            assert time.monotonic() < deadline, "no advertisement"
            opcode, frame = self.ws.recv_data()
            if opcode == 1:
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    for ch in msg["channels"]:
                        self.channels[ch["topic"]] = ch

    def _read(self) -> None:
        try:
            self._read_frames()
        except BaseException as err:   # kept for the test to see (a thread's error is lost)
            self.error = err
            raise

    def _read_frames(self) -> None:
        import websocket

        while not self._stop.is_set():
            try:
                opcode, frame = self.ws.recv_data()
            except websocket.WebSocketTimeoutException:
                continue
            except (websocket.WebSocketConnectionClosedException, OSError):
                return
            if opcode == websocket.ABNF.OPCODE_TEXT:
                msg = json.loads(frame)
                if msg.get("op") == "serverInfo":
                    self.server_info = msg
                elif msg.get("op") == "status":
                    self.statuses.append(msg)
                elif msg.get("op") == "advertise":
                    for ch in msg["channels"]:
                        self.channels[ch["topic"]] = ch
            elif opcode == websocket.ABNF.OPCODE_BINARY and frame[0] == MESSAGE_DATA:
                sub, _t = struct.unpack_from("<IQ", frame, 1)
                self.data.setdefault(sub, []).append(bytes(frame[13:]))
            elif opcode == websocket.ABNF.OPCODE_BINARY and frame[0] == TIME:
                self.times.append(struct.unpack_from("<Q", frame, 1)[0])

    def subscribe(self, sub_id: int, topic: str) -> None:
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sub_id, "channelId": self.channels[topic]["id"]}]}))

    def subscribe_all(self) -> None:
        """Subscribe to every advertised channel in one message."""
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": ch["id"]} for i, ch in enumerate(self.channels.values())]}))

    def advertise(self, channel_id: int, topic: str, schema_name: str,
                  encoding: str = "cdr") -> None:
        """Advertise a channel to publish on (the clientPublish capability)."""
        self.ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": channel_id, "topic": topic, "encoding": encoding,
             "schemaName": schema_name}]}))

    def publish(self, channel_id: int, payload: bytes) -> None:
        self.ws.send_binary(struct.pack("<BI", CLIENT_MESSAGE_DATA, channel_id) + payload)

    def close(self) -> None:
        self._stop.set()
        self.ws.close()
        if self._thread.is_alive():
            self._thread.join(timeout=10)


def _wait(what: str, done: Any, timeout: float = 30.0, client: Client | None = None) -> None:
    deadline = time.monotonic() + timeout
    while not done():
        assert client is None or client.error is None, f"the client failed: {client.error!r}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


def _max_send_buffer() -> int:
    """The most a TCP socket's send buffer grows to here (net.ipv4.tcp_wmem's maximum)."""
    from pathlib import Path

    return int(Path("/proc/sys/net/ipv4/tcp_wmem").read_text().split()[2])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_client_gets_every_topic_advertised_and_the_published_bytes(
        ros_domain_id: int) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64MultiArray

    from unvail.live.foxglove_bridge import FoxgloveBridge
    from unvail.runs.runner import graph_nodes
    from unvail_ros.node_main import spin_until_done
    from unvail_ros.qos import PROTOCOL_QOS

    cfg = PAPER.replace(events_per_frame=150, frames=1, runs=1, seed=9)
    port = _free_port()
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    client = None
    try:
        bs, uav, ues = graph_nodes(context, cfg, ExpertPolicy())
        bridge = FoxgloveBridge(port=port, context=context)
        # what the graph publishes on /x2/scheduling, taken raw by a plain subscriber
        reference: list[bytes] = []
        probe = rclpy.create_node("probe", context=context)
        probe.create_subscription(Float64MultiArray, "/x2/scheduling", reference.append,
                                  PROTOCOL_QOS, raw=True)
        nodes = [bs, uav, *ues, bridge, probe]
        # WHEN the bridge has found the graph's topics and a client subscribes to two
        _wait("the graph's topics", lambda: {"/x2/scheduling", "/uav/relay", "/clock"}
              <= set(bridge.discover()) | set(bridge.channels))
        client = Client(port)
        _wait("the advertisements", lambda: {"/x2/scheduling", "/clock", "/uav/relay"}
              <= set(client.channels))
        # THEN every forwarded channel is advertised as CDR with its ros2msg schema
        x2 = client.channels["/x2/scheduling"]
        assert x2["encoding"] == "cdr" and x2["schemaEncoding"] == "ros2msg"
        assert x2["schemaName"] == "std_msgs/msg/Float64MultiArray"
        assert "float64[] data" in x2["schema"]
        assert "MSG: std_msgs/MultiArrayLayout" in x2["schema"]
        assert set(client.channels) == set(bridge.channels)
        # the bridge reads no topic before a client subscribes to it
        assert bridge.readers == {}
        client.subscribe(1, "/x2/scheduling")
        _wait("the bridge to read /x2/scheduling",
              lambda: bridge.apply() or set(bridge.readers) == {"/x2/scheduling"})
        _wait("its reader matched", lambda: bs.x2_pub.get_subscription_count() >= 3)
        executor = EventsExecutor(context=context)
        for n in nodes:
            executor.add_node(n)
        spin_until_done(executor, bs.done)
        _wait("every X2 record at the client", lambda: len(client.data.get(1, []))
              >= cfg.events_per_frame)
        while len(reference) < cfg.events_per_frame:
            executor.spin_once(timeout_sec=0.05)
        executor.shutdown()
        # AND the client got every X2 record of the run, byte for byte as published (CDR,
        # never re-serialised)
        assert len(reference) == cfg.events_per_frame
        assert client.data[1] == reference
        # AND once the client unsubscribes, the bridge stops reading the topic
        client.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [1]}))
        _wait("the reader destroyed", lambda: bridge.apply() or bridge.readers == {})
        for n in nodes:
            n.destroy_node()
        bridge.close()
    finally:
        if client is not None:
            client.close()
        rclpy.try_shutdown(context=context)


def test_a_client_that_stops_reading_never_stalls_the_lockstep(ros_domain_id: int) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    from unvail.live.foxglove_bridge import FoxgloveBridge
    from unvail.runs.runner import graph_nodes
    from unvail_ros.node_main import spin_until_done

    # GIVEN a run whose messages are many times what the sockets between the server and a
    # client can hold (6 000 events: about 15 MB; the server's send buffer is at most
    # net.ipv4.tcp_wmem's maximum, 4 MB here, the client's receive buffer 4 KB)
    cfg = PAPER.replace(events_per_frame=1000, frames=6, runs=1, seed=2)
    port = _free_port()
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    stuck = None
    bridge = None
    try:
        bs, uav, ues = graph_nodes(context, cfg, ExpertPolicy())
        bridge = FoxgloveBridge(port=port, context=context)
        _wait("the graph's topics", lambda: "/x2/scheduling" in set(bridge.discover())
              | set(bridge.channels))
        # WHEN a client subscribes to every channel and then never reads again
        stuck = Client(port, read=False)
        for i, topic in enumerate(sorted(stuck.channels)):
            stuck.subscribe(100 + i, topic)
        _wait("the bridge to read every topic",
              lambda: bridge.apply() or set(bridge.readers) == set(stuck.channels))  # type: ignore[union-attr]
        executor = EventsExecutor(context=context)
        for n in [bs, uav, *ues, bridge]:
            executor.add_node(n)
        start = time.monotonic()
        done = threading.Thread(target=spin_until_done, args=(executor, bs.done), daemon=True)
        done.start()
        # AND, while the run goes, other clients connect, subscribe to everything at once and
        # drop their connection without a word (no unsubscribe, no close frame)
        churned = 0
        watched = set(stuck.channels)
        while done.is_alive() and churned < 5 and time.monotonic() - start < 120:
            other = Client(port)
            _wait("the advertisements", lambda: watched <= set(other.channels))  # noqa: B023
            other.subscribe_all()
            other._stop.set()
            other.ws.sock.close()
            churned += 1
        done.join(timeout=120)
        # THEN the run completes (the bridge forwarded everything; the stuck socket lost it)
        assert not done.is_alive(), "the lockstep stalled behind a client that stopped reading"
        assert churned >= 1
        # AND the dropped clients' subscriptions are gone: the bridge reads what the stuck
        # client still subscribes to, no more
        def only_the_stuck_clients() -> bool:
            assert bridge is not None
            bridge.apply()
            return set(bridge.readers) == watched and all(
                bridge._watchers[t] == 1 for t in watched)
        _wait("the dropped clients' readers gone", only_the_stuck_clients)
        assert bs.exit_code == 0 and bridge.forwarded > cfg.frames * cfg.events_per_frame
        assert bridge.forwarded_bytes > 2 * _max_send_buffer()
        # AND a new client still connects and is served
        fresh = Client(port)
        _wait("advertisements for a new client", lambda: "/x2/scheduling" in fresh.channels)
        fresh.close()
        assert time.monotonic() - start < 120
        executor.shutdown()
        for n in [bs, uav, *ues, bridge]:
            n.destroy_node()
    finally:
        if stuck is not None:
            stuck.close()
        if bridge is not None:
            bridge.close()
        rclpy.try_shutdown(context=context)


def test_ros2_run_foxglove_node_serves_and_stops_on_ctrl_c(ros_domain_id: int) -> None:
    import os
    import signal
    import subprocess
    import sys

    port = _free_port()
    cmd = [sys.executable, "-c", "from unvail.live.foxglove_bridge import main; main()",
           "--ros-args", "-p", f"port:={port}"]
    env = {**os.environ, "ROS_DOMAIN_ID": str(ros_domain_id)}
    node = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    client = None
    try:
        # WHEN it runs alone, THEN a client connects and sees its own topics advertised
        def connected() -> bool:
            nonlocal client
            try:
                client = Client(port)
                return True
            except OSError:
                assert node.poll() is None, node.communicate()[0]
                return False
        _wait("the server", connected)
        assert client is not None
        _wait("an advertisement", lambda: "/rosout" in client.channels)  # type: ignore[union-attr]
        assert client.channels["/rosout"]["schemaName"] == "rcl_interfaces/msg/Log"
        # AND Ctrl-C stops it
        node.send_signal(signal.SIGINT)
        assert node.wait(timeout=30) == 130
    finally:
        if client is not None:
            client.close()
        if node.poll() is None:
            node.kill()
            node.wait()
    # a bad port is refused naming the parameter
    bad = subprocess.run([*cmd[:-1], "port:=70000"], env=env, capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and "parameter 'port' = 70000 is invalid" in bad.stderr


def test_unvail_launch_foxglove_flown_from_a_client(
        colcon_install: Any, ros_domain_id: int, tiny_config: Any, tmp_path: Any,
        monkeypatch: pytest.MonkeyPatch) -> None:
    from rosbags.typesys import Stores, get_typestore
    from test_launch import Launcher, _gone

    from unvail.data.convert import samples_from_bags
    from unvail.data.demonstrators import demonstrator_per_sample
    from unvail_ros import topics

    # GIVEN `unvail launch --foxglove PORT --policy human --start-paused` with a bag
    port = _free_port()
    out, bag = tmp_path / "out", tmp_path / "bag"
    launcher = Launcher(["--config", str(tiny_config), "--runs", "1", "--frames", "2",
                         "--out", str(out), "--bag", str(bag), "--policy", "human",
                         "--start-paused", "--foxglove", str(port)],
                        colcon_install, ros_domain_id)
    client = None
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")   # to see the nodes
    view = _GraphView()
    try:
        pids = launcher.pids()
        assert "foxglove" in pids
        # (the bridge runs on the nodes' transports, UDP on the loopback only:
        # unvail.system.dds.choose_transport)
        environ = (Path("/proc") / str(pids["foxglove"]) / "environ").read_bytes()
        profile = f"FASTRTPS_DEFAULT_PROFILES_FILE={out / 'fastdds_profile.xml'}".encode()
        assert profile in environ.split(b"\0")
        launcher.wait_for(rf"Foxglove: open ws://127\.0\.0\.1:{port}.*watch and fly")
        # THEN it is paced for a person and waits for the go
        launcher.wait_for(r"paced at real_time_factor 10 for a person watching")
        launcher.wait_for(r"paused before the first event: publish false on /bs/pause")

        # WHEN a client connects, subscribes to the X2 records and flies: a UE, the pace
        # (twice the default), then the go
        def connected() -> bool:
            nonlocal client
            try:
                client = Client(port)
                return True
            except OSError:
                return False
        _wait("the bridge's server", connected, timeout=60)
        assert client is not None
        _wait("the command topics advertised", lambda: {topics.X2, topics.UAV_COMMAND,
                                                        topics.BS_PAUSE}
              <= set(client.channels), timeout=60)  # type: ignore[union-attr]
        client.subscribe(1, topics.X2)
        # (the graph does not wait for viewers: the go comes once the bridge reads X2)
        _wait("the bridge's X2 reader", lambda: "foxglove" in view.subscribers(topics.X2),
              timeout=60)
        client.advertise(1, topics.UAV_COMMAND, "std_msgs/msg/Int32")
        client.advertise(2, topics.BS_REAL_TIME_FACTOR, "std_msgs/Float64", encoding="json")
        client.advertise(3, topics.BS_PAUSE, "std_msgs/msg/Bool", encoding="json")
        uav_log = out / "logs" / "uav.log"

        def commanded() -> bool:
            client.publish(1, b"\x00\x01\x00\x00" + struct.pack("<i", 3))  # type: ignore[union-attr]
            return "serve UE 3 from the next decision" in uav_log.read_text()
        # (publishing again until the UAV has one: the bridge's writers match the UAV's
        # reader a moment after the client's channel is accepted)
        _wait("the UAV to take the command", commanded, timeout=60)

        def started() -> bool:
            client.publish(1, b"\x00\x01\x00\x00" + struct.pack("<i", 3))  # type: ignore[union-attr]
            client.publish(2, b'{"data": 20.0}')  # type: ignore[union-attr]
            client.publish(3, b'{"data": false}')  # type: ignore[union-attr]
            return any(re.search(r"run 0 frame 0", line) for line in launcher.lines)
        # (again until the graph runs, for the same reason, and so that the recorder, which
        # starts after the bridge and the UAV, has them too; the same command again and
        # false on a running graph change nothing)
        _wait("the graph to run", started, timeout=60)
        # AND the X2 records of the running graph reach the client (paced at 20: the run's
        # 200 events last at least 1.7 s)
        _wait("X2 records at the client", lambda: bool(client.data.get(1)), timeout=60,  # type: ignore[union-attr]
              client=client)
        # (and the go and the command again, every 0.2 s, until the launch ends: a reader
        # that matches the bridge's writers late, the recorder under load, still gets them)
        last = [0.0]

        def ended() -> bool:
            import websocket

            if launcher.proc.poll() is not None:
                return True
            if time.monotonic() - last[0] > 0.2:
                last[0] = time.monotonic()
                try:
                    client.publish(1, b"\x00\x01\x00\x00" + struct.pack("<i", 3))  # type: ignore[union-attr]
                    client.publish(3, b'{"data": false}')  # type: ignore[union-attr]
                except (websocket.WebSocketConnectionClosedException, OSError):
                    pass   # the bridge closed: the run is over and the launch is ending
            return False
        _wait("the launch to end", ended, timeout=120)
        # THEN the run completes, every node (the bridge too) ends, and the bag has the
        # person's commands and decisions: every event served UE 3 (the command came first)
        assert launcher.finish(timeout=120) == 0, launcher.output()
        assert all(_gone(pid) for pid in pids.values())
        records = [_record(d) for d in client.data[1]]
        assert {(r[0], r[1]) for r in records} == {(0.0, 1.0)}   # run 0, attempt 1
    finally:
        if client is not None:
            client.close()
        view.close()
        launcher.stop_everything()
    store = get_typestore(Stores.ROS2_JAZZY)
    pause = [store.deserialize_cdr(m, "std_msgs/msg/Bool").data
             for m in _bag_messages(bag, topics.BS_PAUSE)]
    assert pause and set(pause) == {False}
    commands = {store.deserialize_cdr(m, "std_msgs/msg/Int32").data
                for m in _bag_messages(bag, topics.UAV_COMMAND)}
    assert commands == {3}
    factors = {store.deserialize_cdr(m, "std_msgs/msg/Float64").data
               for m in _bag_messages(bag, topics.BS_REAL_TIME_FACTOR)}
    assert factors == {20.0}
    samples = samples_from_bags([bag])
    who = demonstrator_per_sample(samples)
    assert who is not None and set(who) == {"human"} and len(who) == 200
    assert set(samples.ue) == {3}


class _GraphView:
    """A node of the test's own, in the test's ROS_DOMAIN_ID, that looks at the graph."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("graph_view", context=self.context)

    def subscribers(self, topic: str) -> set[str]:
        """The names of the nodes that subscribe to ``topic``."""
        return {i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)}

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _bag_messages(bag: Any, topic: str) -> list[bytes]:
    """The raw CDR bytes of ``topic``'s messages in a bag, in order (rosbags' reader)."""
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [bytes(raw) for _c, _t, raw in reader.messages(connections=conns)]


def _record(data: bytes) -> list[float]:
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    return list(deserialize_message(data, Float64MultiArray).data)


def test_a_command_published_from_a_client_changes_the_next_decision_and_lands_in_the_bag(
        ros_domain_id: int, tmp_path: Any) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions
    from rosbags.typesys import Stores, get_typestore

    from unvail.bags.recorder_node import BagRecorderNode
    from unvail.data.convert import samples_from_bags
    from unvail.data.demonstrators import demonstrator_per_sample
    from unvail.live.foxglove_bridge import FoxgloveBridge
    from unvail.runs.runner import graph_nodes, run_scenario
    from unvail_policy.human import HumanPolicy
    from unvail_ros import topics
    from unvail_ros.node_main import spin_until_done

    cfg = PAPER.replace(events_per_frame=200, frames=1, runs=1, seed=5)
    # the decisions of the human policy with no command: the longest queue at every event
    default = [r.ue for r in run_scenario(cfg, engine="direct", policy=HumanPolicy(),
                                          trace=True).trace]
    port = _free_port()
    bag = tmp_path / "bag"
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    client = None
    bridge = None
    executor = None
    try:
        recorder = BagRecorderNode(bag, scenario=cfg, context=context, parameter_overrides=[
            Parameter("demonstration", value=True)])
        # the BS holds the graph before its first event until /bs/pause says false
        bs, uav, ues = graph_nodes(context, cfg, HumanPolicy(), extra_subscribers=1,
                                   bs_parameters={"start_paused": True, "recorder": True})
        hook = uav._human
        bridge = FoxgloveBridge(port=port, context=context)
        nodes = [recorder, bs, uav, *ues, bridge]
        _wait("the graph's topics", lambda: {topics.UAV_DECISION, topics.X2}
              <= set(bridge.discover()) | set(bridge.channels))
        client = Client(port)
        _wait("the server's info and advertisements", lambda: client.server_info is not None
              and {topics.UAV_DECISION, topics.X2} <= set(client.channels))
        info = client.server_info
        assert {"clientPublish", "time"} <= set(info["capabilities"])
        assert set(info["supportedEncodings"]) == {"cdr", "json"}
        client.subscribe(1, topics.UAV_DECISION)
        # WHEN the client advertises two command channels and two it may not have
        client.advertise(1, topics.BS_PAUSE, "std_msgs/msg/Bool", encoding="json")
        client.advertise(2, topics.UAV_COMMAND, "std_msgs/msg/Int32")
        client.advertise(3, topics.UAV_DECISION, "std_msgs/msg/Float64MultiArray")
        client.advertise(4, topics.UAV_COMMAND, "std_msgs/msg/String")
        # THEN the two others are refused, logged and told to the client
        _wait("the refusals", lambda: len(client.statuses) >= 2)
        assert len(bridge.refused) == 2 and len(bridge._inbound) == 2
        assert f"may not publish on {topics.UAV_DECISION}" in client.statuses[0]["message"]
        assert "takes std_msgs/msg/Int32" in client.statuses[1]["message"]
        client.publish(3, b"\x00\x01\x00\x00" + b"\x00" * 48)   # dropped, never published
        _wait("the bridge to read /uav/decision", lambda: bridge.apply() or (
            topics.UAV_DECISION in bridge.readers and bridge.clock_reader is not None))
        _wait("the readers and writers matched", lambda: (
            hook.decision_pub.get_subscription_count() >= 2
            and bridge._command_pubs[topics.BS_PAUSE].get_subscription_count() >= 2
            and bridge._command_pubs[topics.UAV_COMMAND].get_subscription_count() >= 2))
        executor = EventsExecutor(context=context)
        for n in nodes:
            executor.add_node(n)
        spinner = threading.Thread(target=spin_until_done, args=(executor, bs.done),
                                   daemon=True)
        spinner.start()
        # AND with the graph held before its first event (start_paused), a command (CDR:
        # encapsulation CDR_LE, int32) for a UE the rule would not serve there, then a
        # malformed one, then the pause lifted (JSON)
        _wait("the graph held before its first event", lambda: bs._pacer.holding, timeout=60)
        held = bs._event_clock.event
        assert held == 0 and not client.data.get(1)
        k = (default[held] + 1) % cfg.ue_count
        client.publish(2, b"\x00\x01\x00\x00" + struct.pack("<i", k))
        _wait("the UAV to take the command", lambda: hook.commands == 1)
        client.publish(2, b"\x00\x01")
        _wait("the malformed command refused", lambda: len(bridge.refused) == 3)
        client.publish(1, b'{"data": false}')
        spinner.join(timeout=120)
        assert not spinner.is_alive() and bs.exit_code == 0
        assert bridge.commands == {topics.BS_PAUSE: 1, topics.UAV_COMMAND: 1}
        assert bridge.dropped_messages == 2
        # (the bridge takes the last decisions after the BS is done: spin on until the
        # client has every event's, with a deadline)
        _wait("every decision at the client", lambda: executor.spin_once(timeout_sec=0.05)  # type: ignore[union-attr]
              or len(client.data.get(1, [])) >= cfg.events_per_frame, timeout=60,  # type: ignore[union-attr]
              client=client)
        executor.shutdown()
        executor = None
        recorder.close()
    finally:
        if executor is not None:
            executor.shutdown()
        if client is not None:
            client.close()
        if bridge is not None:
            bridge.close()
        rclpy.try_shutdown(context=context)
    # THEN the decision at the held event is the client's UE, not the rule's, and stays it
    decisions = [_record(d) for d in _bag_messages(bag, topics.UAV_DECISION)]
    assert [int(r[3]) for r in decisions] == list(range(cfg.events_per_frame))
    ue, by, commanded = ([int(r[i]) for r in decisions] for i in (5, 6, 7))
    assert ue[held] == k != default[held]
    assert set(ue[held:]) == {k} and set(by[held:]) == {1} and set(commanded[held:]) == {k}
    # AND the forwarded bytes are the bag's bytes of the same messages
    assert client.data[1] == _bag_messages(bag, topics.UAV_DECISION)
    # AND the commands are in the bag as the terminal's are, the data set marks the person's
    store = get_typestore(Stores.ROS2_JAZZY)
    assert [store.deserialize_cdr(m, "std_msgs/msg/Bool").data
            for m in _bag_messages(bag, topics.BS_PAUSE)] == [False]
    assert [store.deserialize_cdr(m, "std_msgs/msg/Int32").data
            for m in _bag_messages(bag, topics.UAV_COMMAND)] == [k]
    who = demonstrator_per_sample(samples_from_bags([bag]))
    assert who is not None and set(who) == {"human"} and len(who) == cfg.events_per_frame
    # AND the server's time was the graph's simulated time (run 0 starts at 5 s), in order
    assert client.times and client.times == sorted(client.times)
    assert client.times[0] >= 5e9 and client.times[-1] <= 5e9 + decisions[-1][4] * 1e9
