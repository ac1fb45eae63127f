"""A live view of a running graph for Foxglove: every topic over the Foxglove WebSocket protocol.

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

The server listens on 127.0.0.1 unless told otherwise: anyone who reaches the port can watch.

Run it beside any graph (same ``ROS_DOMAIN_ID``), then open ``ws://127.0.0.1:8765`` in
Foxglove:

    ros2 run unvail foxglove_node --ros-args -p port:=8765 -p host:=127.0.0.1

This is the first step of issue 19: forwarding. Commands from Foxglove (client publishing),
pacing for a person and ``unvail launch --foxglove`` come next (``docs/viewers.md``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from unvail_ros.graph_node import GraphNode

__all__ = ["FoxgloveBridge", "DISCOVERY_S", "ros2msg_schema", "main"]

#: How often the bridge looks for topics it does not forward yet.
DISCOVERY_S = 1.0
#: How often it applies the clients' subscribes and unsubscribes.
APPLY_S = 0.05
#: The bridge's readers: best effort (a viewer never holds a writer back; it matches reliable
#: and transient-local writers alike), volatile, a deep queue.
VIEWER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)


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


class FoxgloveBridge(GraphNode):
    """Forwards every topic of the graph to a Foxglove WebSocket server (module docstring).
    ``server`` is ``foxglove.start_server``'s, or one the caller started."""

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
        bridge = self

        class _Listener(foxglove.ServerListener):  # type: ignore[misc,name-defined]
            def on_subscribe(self, client: Any, channel: Any) -> None:
                with bridge._lock:
                    bridge._changes.append((channel.topic, 1))

            def on_unsubscribe(self, client: Any, channel: Any) -> None:
                with bridge._lock:
                    bridge._changes.append((channel.topic, -1))

        try:
            self.server = server if server is not None else foxglove.start_server(
                name="unvail", host=host, port=port, server_listener=_Listener())
        except Exception as err:   # the port taken, an address not here
            raise ConfigError(f"cannot serve Foxglove on {host}:{port} ({err}); give another "
                              "port with -p port:=N") from err
        self.channels: dict[str, Any] = {}
        self.readers: dict[str, Any] = {}   # topic -> the ROS subscription, while watched
        self._watchers: dict[str, int] = {}
        self._types: dict[str, Any] = {}
        self.skipped: dict[str, str] = {}   # topic -> why it is not forwarded
        self.forwarded = 0          # messages
        self.forwarded_bytes = 0
        self._timer = self.create_timer(DISCOVERY_S, self.discover)
        self._apply_timer = self.create_timer(APPLY_S, self.apply)

    def apply(self) -> None:
        """Create the subscriptions of topics a client now watches, destroy those of topics
        nobody watches any more."""
        with self._lock:
            changes, self._changes = self._changes, []
        for topic, step in changes:
            n = self._watchers[topic] = max(0, self._watchers.get(topic, 0) + step)
            if n and topic not in self.readers and topic in self.channels:
                self.readers[topic] = self.create_subscription(
                    self._types[topic], topic, self._forwarder(self.channels[topic]),
                    VIEWER_QOS, raw=True)
            elif not n and topic in self.readers:
                self.destroy_subscription(self.readers.pop(topic))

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
                msg_class = _msg_class(type_name)
            except Exception as err:  # a type this Python cannot load
                self.skipped[topic] = f"type {type_name} unknown here ({err})"
                log = self.get_logger()  # type: ignore[no-untyped-call]
                log.warning(f"not forwarding {topic}: {self.skipped[topic]}")
                continue
            channel = self._foxglove.Channel(
                topic, message_encoding="cdr",
                schema=self._foxglove.Schema(name=type_name, encoding="ros2msg", data=schema))
            self.channels[topic] = channel
            self._types[topic] = msg_class
            new.append(topic)
        return new

    def _forwarder(self, channel: Any) -> Callable[[bytes], None]:
        log = channel.log

        def forward(data: bytes) -> None:
            log(data)
            self.forwarded += 1
            self.forwarded_bytes += len(data)
        return forward

    def close(self) -> None:
        self.server.stop()


def _msg_class(type_name: str) -> Any:
    from unvail_ros.topics import msg_class

    return msg_class(type_name)


def main(args: list[str] | None = None) -> None:
    """``ros2 run unvail foxglove_node``: the bridge until Ctrl-C or SIGTERM."""
    from unvail_ros.node_main import run_node

    raise SystemExit(run_node(FoxgloveBridge, args))
