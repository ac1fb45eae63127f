"""The base of every node of this graph: an rclpy ``Node`` whose publishers and subscriptions
carry no DDS status-event handlers.

Why: with rmw_fastrtps 8.4.3 (ROS 2 Jazzy, the wheels pinned here) a QoS status event can
deadlock a process. A Fast DDS thread holds a DataReader's (or DataWriter's) mutex while it
calls the rmw listener, which then takes the rmw event mutex; the executor thread, in
``take_event`` or ``set_on_new_event_callback``, holds that event mutex and asks the reader
for its status, which takes the reader's mutex. Each thread waits for the other forever
(an AB-BA deadlock; fixed upstream in ros2/rmw_fastrtps pull request 890, mid-2026, not in the
Jazzy wheels). rclpy gives every publisher and subscription two such handlers by default
(incompatible QoS, incompatible type), registered with ``set_on_new_event_callback`` when
the node is added to an executor, and the BS used liveliness and match events to watch its
peers. Seen here: a launched graph in which the BS's main thread was blocked in
``EventHandler.take_data`` with no CPU used for minutes, no node logging anything (the
start-up hang of a fresh clone's ``make test`` and of chaos trials).

So no node of this graph creates status-event handlers: ``create_publisher`` and
``create_subscription`` default to callbacks without rclpy's default handlers, and the BS
watches its peers by their heartbeats and matched counts (``unvail_bs.faults``), which take no
event mutex. What is lost: rclpy's warning when a foreign endpoint offers an incompatible QoS
or type on one of our topics (``ros2 topic info -v`` shows the QoS of every endpoint).
"""

from __future__ import annotations

from typing import Any

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node

__all__ = ["GraphNode"]


class GraphNode(Node):
    """``rclpy.node.Node`` whose endpoints get no status-event handlers (module docstring).
    An endpoint created with explicit ``event_callbacks`` still gets exactly those."""

    def create_publisher(self, *args: Any, **kwargs: Any) -> Any:
        if kwargs.get("event_callbacks") is None:
            kwargs["event_callbacks"] = PublisherEventCallbacks(use_default_callbacks=False)
        return super().create_publisher(*args, **kwargs)

    def create_subscription(self, *args: Any, **kwargs: Any) -> Any:
        if kwargs.get("event_callbacks") is None:
            kwargs["event_callbacks"] = SubscriptionEventCallbacks(use_default_callbacks=False)
        return super().create_subscription(*args, **kwargs)
