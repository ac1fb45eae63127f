"""Byte-exact CDR encoding of the graph's messages, shared by the nodes and the direct engine.

The nodes publish these bytes directly (``Publisher.publish(bytes)``) and subscribe with
``raw=True``, which skips rclpy's per-message Python conversion; the direct engine writes the very
same bytes into its bags. Tests check every encoder against ``rclpy.serialization`` and rosbags.

Layout (little-endian CDR, as ROS 2 writes it): a 4-byte encapsulation header, then the fields
with natural alignment counted from the end of the header.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from functools import lru_cache, partial
from typing import Any

from .topics import Record

__all__ = ["RecordCodec", "encode_clock", "decode_clock", "encode_point_stamped",
           "encode_pose_stamped", "encode_battery_state", "CodecError", "raw_publish"]

_HEADER = b"\x00\x01\x00\x00"


class CodecError(ValueError):
    """A message's bytes do not have the layout this codec expects."""


def _string(s: str, offset: int) -> tuple[bytes, int]:
    """CDR string at ``offset`` (from the header end): uint32 length incl. NUL, bytes, NUL."""
    pad = (-offset) % 4
    raw = s.encode() + b"\x00"
    return b"\x00" * pad + struct.pack("<I", len(raw)) + raw, offset + pad + 4 + len(raw)


class RecordCodec:
    """Encoder/decoder of one protocol topic's ``Float64MultiArray`` records."""

    __slots__ = ("record", "n", "_prefix", "_struct", "_data_start")

    def __init__(self, record: Record) -> None:
        self.record = record
        self.n = len(record.fields)
        body = struct.pack("<I", 1)                      # layout.dim: one dimension
        label, off = _string(record.label, 4)
        body += label
        pad = (-off) % 4
        body += b"\x00" * pad + struct.pack("<III", self.n, self.n, 0)  # size, stride, offset
        off += pad + 12
        body += struct.pack("<I", self.n)                # data: sequence length
        off += 4
        pad = (-off) % 8
        body += b"\x00" * pad
        self._prefix = _HEADER + body
        self._data_start = len(self._prefix)
        self._struct = struct.Struct(f"<{self.n}d")

    def encode(self, values: Sequence[float]) -> bytes:
        return self._prefix + self._struct.pack(*values)

    def decode(self, data: bytes | memoryview) -> tuple[float, ...]:
        """The record's values; raises ``CodecError`` if the bytes are not this record."""
        if len(data) != self._data_start + 8 * self.n or \
                bytes(data[:self._data_start]) != self._prefix:
            raise CodecError(f"message is not a {self.record.topic} record with fields "
                             f"{self.record.label!r} ({len(data)} bytes)")
        return self._struct.unpack_from(data, self._data_start)

    def decode_unchecked(self, data: bytes | memoryview) -> tuple[float, ...]:
        """Fast path for bytes from a trusted publisher of the same layout."""
        return self._struct.unpack_from(data, self._data_start)

    def packer(self) -> Callable[..., bytes]:
        """``pack(*values)``: the same bytes as ``encode(values)`` in one C call (the prefix is
        a ``{k}s`` field of one ``Struct``, bound with ``functools.partial``)."""
        return partial(struct.Struct(f"<{self._data_start}s{self.n}d").pack, self._prefix)

    def unpacker(self, fields: Sequence[str] | None = None,
                 ) -> Callable[[bytes], tuple[float, ...]]:
        """``unpack(message)``: the values of ``fields`` (all by default; a selection must be
        in record order), skipping the rest with pad bytes, in one C call. Raises
        ``struct.error`` if the message is not exactly this record's size."""
        names = self.record.fields
        if fields is None:
            return struct.Struct(f"<{self._data_start}x{self.n}d").unpack
        at = [names.index(f) for f in fields]
        if at != sorted(set(at)):
            raise ValueError(f"fields {tuple(fields)} must be distinct and in record order "
                             f"{names}")
        fmt, pos = f"<{self._data_start}x", 0
        for i in at:
            if i > pos:
                fmt += f"{8 * (i - pos)}x"
            fmt += "d"
            pos = i + 1
        if pos < self.n:
            fmt += f"{8 * (self.n - pos)}x"
        return struct.Struct(fmt).unpack

    @property
    def data_offset(self) -> int:
        """Byte offset of the first float64 value in an encoded message."""
        return self._data_start

    @property
    def size(self) -> int:
        return self._data_start + 8 * self.n


def raw_publish(publisher: Any) -> Callable[[bytes], None]:
    """``send(data)``: publish encoded bytes on an rclpy ``Publisher``.

    The C-level raw publish where rclpy has it (``Publisher.publish`` checks the
    argument's type and guards the handle on every call, a microsecond or two of Python per
    message; the nodes publish only bytes from these codecs, from their executor's thread,
    while the publisher lives), else ``Publisher.publish``: see ``unvail_ros.compat``.
    """
    from .compat import publisher_sender

    return publisher_sender(publisher)


_CLOCK = struct.Struct("<4siI")


def encode_clock(ns: int) -> bytes:
    """``rosgraph_msgs/msg/Clock`` at ``ns`` nanoseconds."""
    sec, nsec = divmod(ns, 1_000_000_000)
    return _CLOCK.pack(_HEADER, sec, nsec)


def decode_clock(data: bytes | memoryview) -> int:
    sec: int
    nsec: int
    sec, nsec = struct.unpack_from("<iI", data, 4)
    return sec * 1_000_000_000 + nsec


@lru_cache(maxsize=32)
def _stamped(frame_id: str, tail: str) -> tuple[struct.Struct, bytes]:
    """``(struct, frame_id bytes)`` of a message that is a ``std_msgs/Header`` then ``tail``
    (a ``struct`` format of float64s): the struct packs ``_HEADER, sec, nanosec, frame_id
    bytes (CDR string and padding to 8), *tail values``. Built once per layout."""
    s, off = _string(frame_id, 8)
    head = s + b"\x00" * ((-off) % 8)
    return struct.Struct(f"<4siI{len(head)}s{tail}"), head


def encode_point_stamped(ns: int, frame_id: str, x: float, y: float, z: float) -> bytes:
    """``geometry_msgs/msg/PointStamped``."""
    sec, nsec = divmod(ns, 1_000_000_000)
    layout, head = _stamped(frame_id, "3d")
    return layout.pack(_HEADER, sec, nsec, head, x, y, z)


def encode_pose_stamped(ns: int, frame_id: str, x: float, y: float, z: float,
                        yaw: float) -> bytes:
    """``geometry_msgs/msg/PoseStamped`` with orientation a rotation of ``yaw`` about z."""
    sec, nsec = divmod(ns, 1_000_000_000)
    layout, head = _stamped(frame_id, "7d")
    return layout.pack(_HEADER, sec, nsec, head, x, y, z, 0.0, 0.0, math.sin(yaw / 2),
                       math.cos(yaw / 2))


# sensor_msgs/BatteryState constants
POWER_SUPPLY_STATUS_DISCHARGING = 2
POWER_SUPPLY_HEALTH_GOOD = 1
POWER_SUPPLY_HEALTH_DEAD = 4
POWER_SUPPLY_TECHNOLOGY_LIPO = 3


@lru_cache(maxsize=32)
def _battery_tail(frame_id: str, location: str) -> tuple[struct.Struct, bytes, bytes]:
    """``(struct, frame_id bytes, strings after the status bytes)`` of a BatteryState."""
    s, off = _string(frame_id, 8)
    pad = (-off) % 4
    off += pad + 28 + 4 + 8                # 7 float32, 4 status bytes, 2 empty sequences
    loc, off = _string(location, off)
    serial, off = _string("", off)
    strings = loc + serial
    head = s + b"\x00" * pad
    return struct.Struct(f"<4siI{len(head)}s7fBBB?II{len(strings)}s"), head, strings


def encode_battery_state(ns: int, frame_id: str, percentage: float, present: bool = True,
                         location: str = "uav") -> bytes:
    """``sensor_msgs/msg/BatteryState``: only ``percentage`` (0..1) is known; the other
    measurements are NaN, as the message's documentation asks for unknown values."""
    sec, nsec = divmod(ns, 1_000_000_000)
    layout, head, strings = _battery_tail(frame_id, location)
    nan = math.nan
    health = POWER_SUPPLY_HEALTH_GOOD if percentage > 0 else POWER_SUPPLY_HEALTH_DEAD
    return layout.pack(_HEADER, sec, nsec, head, nan, nan, nan, nan, nan, nan, percentage,
                       POWER_SUPPLY_STATUS_DISCHARGING, health, POWER_SUPPLY_TECHNOLOGY_LIPO,
                       present, 0, 0, strings)    # cell_voltage[], cell_temperature[] empty
