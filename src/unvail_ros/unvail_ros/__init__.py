"""Shared ROS 2 adapters of UnVAIL: topics, the CDR codec, QoS profiles and parameters."""

from __future__ import annotations

__all__: list[str] = []
