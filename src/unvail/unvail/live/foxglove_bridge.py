"""A live view of a running graph for Foxglove: every topic over the Foxglove WebSocket protocol,
and a person's commands back from Foxglove's panels.

``FoxgloveBridge`` is a node that finds the graph's topics (every ``DISCOVERY_S`` s), takes
each topic's messages raw (the CDR bytes as published, never deserialised) and logs them on a
``foxglove-sdk`` channel of the same name with message encoding ``cdr`` and the type's
``ros2msg`` schema (the definition with its dependencies, as rosbag2 and MCAP files carry it),
as ``foxglove_bridge`` does. A client (Foxglove, ``@foxglove/ws-protocol``) subscribes to any
channel; a slow client loses messages on its own socket, the node and the graph go on.

Every topic is advertised, but the bridge reads a topic only while some client subscribes to
its channel: a graph nobody watches pays no delivery to the bridge. The server's callbacks
(its own threads) only queue the changes; the node's timer (every ``APPLY_S``) creates and
destroys the ROS subscriptions, in the executor's thread.

**Time.** While a client watches any channel, the bridge also reads ``/clock`` and sends each
one as the server's time (the protocol's ``time`` capability), so Foxglove plays in the
graph's simulated time; every message it forwards is stamped with the latest ``/clock``.

**Commands.** A client may publish (the ``clientPublish`` capability, encodings ``cdr`` and
``json``) on the topics a person already commands the graph with, ``COMMANDS``:
``/uav/command`` (``std_msgs/msg/Int32``: the UE to serve, policy ``human``),
``/uav/autopilot`` and ``/bs/pause`` (``std_msgs/msg/Bool``) and ``/bs/real_time_factor``
(``std_msgs/msg/Float64``). The bridge checks each message against its type and publishes it
into the graph with ``COMMAND_QOS``, as the terminal teleop does: a decision from Foxglove lands
in the bag and the data set as the person's, like one from the terminal. A channel on any
other topic, with another schema or another encoding, is refused: logged, counted, and sent
back to the client as a status message; its messages are dropped.

The server listens on 127.0.0.1 unless told otherwise: anyone who reaches the port can watch
the graph and fly the UAV.

Run it beside any graph (same ``ROS_DOMAIN_ID``), then open ``ws://127.0.0.1:8765`` in
Foxglove (``docs/viewers.md``):

    ros2 run unvail foxglove_node --ros-args -p port:=8765 -p host:=127.0.0.1
"""

from __future__ import annotations

import contextlib
import json
import struct
import threading
from collections import Counter
from collections.abc import Callable
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from unvail_ros import topics
from unvail_ros.graph_node import GraphNode
from unvail_ros.qos import COMMAND_QOS
from unvail_ros.topics import CLOCK, CLOCK_TYPE, msg_class

__all__ = ["FoxgloveBridge", "DISCOVERY_S", "COMMANDS", "ENCODINGS", "ros2msg_schema",
           "clock_nanoseconds", "main"]

#: How often the bridge looks for topics it does not forward yet.
DISCOVERY_S = 1.0
#: How often it applies the clients' subscribes and unsubscribes.
APPLY_S = 0.05
#: The bridge's readers: best effort (a viewer never holds a writer back; it matches reliable
#: and transient-local writers alike), volatile, a deep queue.
VIEWER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
#: What a client may publish: a person's command topics, each with its one type.
COMMANDS = {topics.UAV_COMMAND: topics.INT32, topics.UAV_AUTOPILOT: topics.BOOL,
            topics.BS_PAUSE: topics.BOOL, topics.BS_REAL_TIME_FACTOR: topics.FLOAT64}
#: The message encodings a client may publish in.
ENCODINGS = ("cdr", "json")


def ros2msg_schema(type_name: str) -> bytes:
    """The ``ros2msg`` schema of ``pkg/msg/Name``: its definition and its dependencies', as
    rosbag2 writes it into MCAP files (rosbags' Jazzy type store)."""
    from rosbags.typesys import Stores, get_typestore

    text, _ = _typestore(get_typestore, Stores.ROS2_JAZZY).generate_msgdef(type_name,
                                                                            ros_version=2)
    return str(text).encode()


_STORE: list[Any] = []


def _typestore(get: Callable[[Any], Any], store: Any) -> Any:
    if not _STORE:
        _STORE.append(get(store))
    return _STORE[0]


def clock_nanoseconds(data: bytes) -> int:
    """The time of a raw ``rosgraph_msgs/msg/Clock`` (its CDR bytes), in nanoseconds."""
    little = len(data) >= 2 and data[1] & 1   # the encapsulation: CDR_LE 0x0001, CDR_BE 0x0000
    sec, nanosec = struct.unpack_from("<iI" if little else ">iI", data, 4)
    return int(sec) * 1_000_000_000 + int(nanosec)


def command_type(schema_name: str) -> str:
    """``pkg/msg/Name`` for ``pkg/msg/Name`` or ``pkg/Name`` (how ROS 1 tools name it)."""
    parts = schema_name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else schema_name


class FoxgloveBridge(GraphNode):
    """Forwards every topic of the graph to a Foxglove WebSocket server and a client's
    commands into the graph (module docstring). ``server`` is ``foxglove.start_server``'s, or
    one the caller started (then with ``server_listener=bridge.listener`` and the
    capabilities of ``capabilities()``)."""

    def __init__(self, *, host: str | None = None, port: int | None = None, server: Any = None,
                 context: Any = None, node_name: str = "foxglove", **kwargs: Any) -> None:
        super().__init__(node_name, context=context, **kwargs)
        import foxglove

        from unvail_model.errors import ConfigError

        # parameters (``-p port:=...``), unless given here
        self.declare_parameter("host", "127.0.0.1")
        self.declare_parameter("port", 8765)
        host = host if host is not None else str(self.get_parameter("host").value)
        port = port if port is not None else int(self.get_parameter("port").value)
        if not 0 <= port <= 65535:
            raise ConfigError(f"parameter 'port' = {port} is invalid: allowed 0..65535")
        self._foxglove = foxglove
        self._changes: list[tuple[str, int]] = []   # (topic, +1 subscribe / -1 unsubscribe)
        self._lock = threading.Lock()
        # the command publishers, made here (the server's threads publish on them)
        self._command_pubs = {topic: self.create_publisher(msg_class(t), topic, COMMAND_QOS)
                              for topic, t in COMMANDS.items()}
        # a client's accepted channels: (client id, channel id) -> (topic, encoding)
        self._inbound: dict[tuple[int, int], tuple[str, str]] = {}
        self.commands: Counter[str] = Counter()   # messages published into the graph, per topic
        self.refused: list[str] = []              # why each refused channel or message was
        self.dropped_messages = 0                 # messages on a refused or unknown channel
        self.listener = self._make_listener(foxglove)
        try:
            self.server = server if server is not None else foxglove.start_server(
                name="unvail", host=host, port=port, server_listener=self.listener,
                capabilities=self.capabilities(), supported_encodings=list(ENCODINGS))
        except Exception as err:   # the port taken, an address not here
            raise ConfigError(f"cannot serve Foxglove on {host}:{port} ({err}); give another "
                              "port with -p port:=N") from err
        self.channels: dict[str, Any] = {}
        self.readers: dict[str, Any] = {}   # topic -> the ROS subscription, while watched
        self.clock_reader: Any = None       # /clock, while a client watches anything
        self.sim_time_ns: int | None = None  # the latest /clock: the server's time
        self._watchers: dict[str, int] = {}
        self._types: dict[str, Any] = {}
        self.skipped: dict[str, str] = {}   # topic -> why it is not forwarded
        self.forwarded = 0          # messages
        self.forwarded_bytes = 0
        self._timer = self.create_timer(DISCOVERY_S, self.discover)
        self._apply_timer = self.create_timer(APPLY_S, self.apply)

    def capabilities(self) -> list[Any]:
        c = self._foxglove.Capability
        return [c.ClientPublish, c.Time]

    def _make_listener(self, foxglove: Any) -> Any:
        bridge = self

        class _Listener(foxglove.ServerListener):  # type: ignore[misc]
            def on_subscribe(self, client: Any, channel: Any) -> None:
                with bridge._lock:
                    bridge._changes.append((channel.topic, 1))

            def on_unsubscribe(self, client: Any, channel: Any) -> None:
                with bridge._lock:
                    bridge._changes.append((channel.topic, -1))

            def on_client_advertise(self, client: Any, channel: Any) -> None:
                bridge.client_advertised(int(client.id), channel)

            def on_client_unadvertise(self, client: Any, client_channel_id: int) -> None:
                with bridge._lock:
                    bridge._inbound.pop((int(client.id), int(client_channel_id)), None)

            def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
                bridge.client_message(int(client.id), int(client_channel_id), data)

        return _Listener()

    # -- commands from clients (the server's threads) ----------------------------------------
    def client_advertised(self, client: int, channel: Any) -> bool:
        """Accept a client's channel on a command topic with its type and an encoding of
        ``ENCODINGS``; refuse (log, count, tell the client) anything else."""
        topic, encoding = str(channel.topic), str(channel.encoding)
        schema = command_type(str(channel.schema_name or ""))
        wanted = COMMANDS.get(topic)
        if wanted is None:
            allowed = ", ".join(f"{t} ({m})" for t, m in COMMANDS.items())
            return self._refuse(f"client {client} may not publish on {topic}: a client may "
                                f"publish only on {allowed}")
        if schema != wanted:
            return self._refuse(f"client {client}'s channel on {topic} has schema "
                                f"{channel.schema_name!r}: {topic} takes {wanted}")
        if encoding not in ENCODINGS:
            return self._refuse(f"client {client}'s channel on {topic} has encoding "
                                f"{encoding!r}: allowed {', '.join(ENCODINGS)}")
        with self._lock:
            self._inbound[(client, int(channel.id))] = (topic, encoding)
        self._log().info(f"client {client} publishes on {topic} ({encoding})")
        return True

    def client_message(self, client: int, channel_id: int, data: bytes) -> bool:
        """Publish a client's message into the graph if its channel was accepted and it is a
        valid message of the topic's type."""
        with self._lock:
            inbound = self._inbound.get((client, channel_id))
        if inbound is None:
            self.dropped_messages += 1
            return False
        topic, encoding = inbound
        cls = msg_class(COMMANDS[topic])
        try:
            msg = _decode(cls, bytes(data), encoding)
        except Exception as err:   # anything a client can send: bad JSON, short CDR, bad fields
            self.dropped_messages += 1
            return self._refuse(f"client {client}'s message on {topic} is not a valid "
                                f"{COMMANDS[topic]} in {encoding} ({err}); dropped")
        try:
            self._command_pubs[topic].publish(msg)
        except Exception as err:   # the node shut down meanwhile
            self._log().warning(f"client {client}'s message on {topic} not published: {err}")
            return False
        self.commands[topic] += 1
        self._log().info(f"client {client}: {topic} data={msg.data!r}")
        return True

    def _refuse(self, why: str) -> bool:
        self.refused.append(why)
        self._log().warning(f"refused: {why}")
        with contextlib.suppress(Exception):   # the server stopping; the log has it
            self.server.publish_status(why, self._foxglove.websocket.StatusLevel.Warning)
        return False

    def _log(self) -> Any:
        return self.get_logger()  # type: ignore[no-untyped-call]

    # -- forwarding (the executor's thread) --------------------------------------------------
    def apply(self) -> None:
        """Create the subscriptions of topics a client now watches, destroy those of topics
        nobody watches any more; read ``/clock`` (the server's time) while anything is
        watched."""
        with self._lock:
            changes, self._changes = self._changes, []
        for topic, step in changes:
            n = self._watchers[topic] = max(0, self._watchers.get(topic, 0) + step)
            if topic == CLOCK:
                continue   # the clock reader forwards it
            if n and topic not in self.readers and topic in self.channels:
                self.readers[topic] = self.create_subscription(
                    self._types[topic], topic, self._forwarder(self.channels[topic]),
                    VIEWER_QOS, raw=True)
            elif not n and topic in self.readers:
                self.destroy_subscription(self.readers.pop(topic))
        watching = any(self._watchers.values())
        if watching and self.clock_reader is None:
            self.clock_reader = self.create_subscription(
                msg_class(CLOCK_TYPE), CLOCK, self._on_clock, VIEWER_QOS, raw=True)
        elif not watching and self.clock_reader is not None:
            self.destroy_subscription(self.clock_reader)
            self.clock_reader = None
        if self._watchers.get(CLOCK) and CLOCK in self.channels and self.clock_reader:
            self.readers[CLOCK] = self.clock_reader
        else:
            self.readers.pop(CLOCK, None)

    def discover(self) -> list[str]:
        """Advertise the topics not advertised yet; returns the new ones."""
        new = []
        for topic, types in self.get_topic_names_and_types():
            if topic in self.channels or topic in self.skipped:
                continue
            if len(types) != 1:
                self.skipped[topic] = f"{len(types)} types on one topic: {', '.join(types)}"
                continue
            type_name = types[0]
            try:
                schema = ros2msg_schema(type_name)
                cls = msg_class(type_name)
            except Exception as err:  # a type this Python cannot load
                self.skipped[topic] = f"type {type_name} unknown here ({err})"
                self._log().warning(f"not forwarding {topic}: {self.skipped[topic]}")
                continue
            channel = self._foxglove.Channel(
                topic, message_encoding="cdr",
                schema=self._foxglove.Schema(name=type_name, encoding="ros2msg", data=schema))
            self.channels[topic] = channel
            self._types[topic] = cls
            new.append(topic)
        return new

    def _on_clock(self, data: bytes) -> None:
        ns = self.sim_time_ns = clock_nanoseconds(data)
        self.server.broadcast_time(ns)
        if self._watchers.get(CLOCK) and CLOCK in self.channels:
            self.channels[CLOCK].log(data, log_time=ns)
            self.forwarded += 1
            self.forwarded_bytes += len(data)

    def _forwarder(self, channel: Any) -> Callable[[bytes], None]:
        log = channel.log

        def forward(data: bytes) -> None:
            log(data, log_time=self.sim_time_ns)
            self.forwarded += 1
            self.forwarded_bytes += len(data)
        return forward

    def close(self) -> None:
        self.server.stop()


def _decode(cls: Any, data: bytes, encoding: str) -> Any:
    """A message of ``cls`` from a client's bytes: CDR, or JSON of its fields."""
    if encoding == "cdr":
        from rclpy.serialization import deserialize_message

        return deserialize_message(data, cls)
    fields = json.loads(data)
    if not isinstance(fields, dict):
        raise ValueError(f"JSON {type(fields).__name__}, not an object of fields")
    msg = cls()
    for name, value in fields.items():
        if name not in cls.get_fields_and_field_types():
            raise ValueError(f"no field {name!r}")
        setattr(msg, name, value)   # the message's setter checks the type and range
    return msg


def main(args: list[str] | None = None) -> None:
    """``ros2 run unvail foxglove_node``: the bridge until Ctrl-C or SIGTERM."""
    from unvail_ros.node_main import run_node

    raise SystemExit(run_node(FoxgloveBridge, args))
