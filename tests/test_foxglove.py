"""The Foxglove live view (unvail.live.foxglove_bridge), read by a client written here from the
Foxglove WebSocket protocol's published specification (not the project's server code): the
advertised channels and schemas, and the forwarded bytes of a subscribed topic equal to what
the graph published."""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from typing import Any

import pytest

from unvail_model import PAPER, ExpertPolicy

pytestmark = pytest.mark.ros

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01   # binary opcode: uint8 op, uint32 subscription id, uint64 time, payload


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
                elif msg.get("op") == "advertise":
                    for ch in msg["channels"]:
                        self.channels[ch["topic"]] = ch
            elif opcode == websocket.ABNF.OPCODE_BINARY and frame[0] == MESSAGE_DATA:
                sub, _t = struct.unpack_from("<IQ", frame, 1)
                self.data.setdefault(sub, []).append(bytes(frame[13:]))

    def subscribe(self, sub_id: int, topic: str) -> None:
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sub_id, "channelId": self.channels[topic]["id"]}]}))

    def close(self) -> None:
        self._stop.set()
        self.ws.close()
        if self._thread.is_alive():
            self._thread.join(timeout=10)


def _wait(what: str, done: Any, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not done():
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
        done.join(timeout=120)
        # THEN the run completes (the bridge forwarded everything; the stuck socket lost it)
        assert not done.is_alive(), "the lockstep stalled behind a client that stopped reading"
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


def test_unvail_launch_foxglove_serves_the_separate_process_graph(
        colcon_install: Any, ros_domain_id: int, tiny_config: Any, tmp_path: Any) -> None:
    import signal

    from test_launch import Launcher, _gone

    # GIVEN `unvail launch --foxglove PORT` of a run far longer than the test (interrupted)
    port = _free_port()
    launcher = Launcher(["--config", str(tiny_config), "--runs", "1", "--frames", "5000",
                         "--out", str(tmp_path / "out"), "--foxglove", str(port)],
                        colcon_install, ros_domain_id)
    client = None
    try:
        pids = launcher.pids()
        assert "foxglove" in pids
        launcher.wait_for(rf"Foxglove: open ws://127\.0\.0\.1:{port}")
        launcher.wait_for(r"run 0 frame \d+")   # the graph runs

        # WHEN a client connects and subscribes to the X2 records
        def connected() -> bool:
            nonlocal client
            try:
                client = Client(port)
                return True
            except OSError:
                return False
        _wait("the bridge's server", connected, timeout=60)
        assert client is not None
        _wait("/x2/scheduling advertised", lambda: "/x2/scheduling" in client.channels,  # type: ignore[union-attr]
              timeout=60)
        client.subscribe(1, "/x2/scheduling")
        # THEN X2 records of the running graph arrive as CDR (Float64MultiArray: the
        # encapsulation header, then the layout and the record's floats)
        _wait("X2 records", lambda: len(client.data.get(1, [])) >= 10, timeout=60)  # type: ignore[union-attr]
        record = client.data[1][0]
        assert record[:4] in (b"\x00\x01\x00\x00", b"\x00\x00\x00\x00") and len(record) > 40
        # AND Ctrl-C ends the launch and every node, the bridge too
        launcher.proc.send_signal(signal.SIGINT)
        launcher.finish(timeout=120)
        assert all(_gone(pid) for pid in pids.values())
    finally:
        if client is not None:
            client.close()
        launcher.stop_everything()
