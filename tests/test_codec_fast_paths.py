"""The nodes' one-call codec paths write and read exactly the bytes of the reference encoders,
and the telemetry encoders (zero-padded, cached layouts) what rclpy serializes."""

from __future__ import annotations

import math
import random
import struct

import pytest

from unvail_ros import codec, topics
from unvail_ros.codec import RecordCodec


@pytest.mark.parametrize("ue_count", [1, 5, 8])
def test_packer_and_unpacker_match_encode_and_decode(ue_count: int) -> None:
    rnd = random.Random(ue_count)
    for record in topics.protocol_topics(ue_count):
        c = RecordCodec(record)
        values = [float(rnd.randrange(0, 300)) if i < 9 else rnd.uniform(-1e6, 1e6)
                  for i in range(c.n)]
        data = c.encode(values)
        assert c.packer()(*values) == data
        assert c.unpacker()(data) == c.decode(data) == tuple(values)
        # a selection, with gaps at the start, in the middle and at the end
        fields = record.fields[1:-1:2]
        assert c.unpacker(fields)(data) == tuple(values[1:-1:2])


def test_unpacker_rejects_a_message_of_another_size() -> None:
    c = RecordCodec(topics.Record(topics.poll_topic(0), topics.POLL_FIELDS))
    with pytest.raises(struct.error):
        c.unpacker()(c.encode([0, 1, 0, 0, 0.0, 0, 1.0]) + b"\x00" * 8)


def test_unpacker_rejects_fields_out_of_order() -> None:
    c = RecordCodec(topics.Record(topics.RELAY, topics.RELAY_FIELDS))
    with pytest.raises(ValueError, match="record order"):
        c.unpacker(("time", "run"))


def _same(ours: bytes, msg: object) -> bool:
    """rclpy leaves CDR padding bytes uninitialised, so compare sizes and decoded fields (NaN
    equal to NaN) rather than bytes; ours pads with zeros."""
    from rclpy.serialization import deserialize_message, serialize_message

    if len(ours) != len(serialize_message(msg)):
        return False
    return _fields(deserialize_message(ours, type(msg))) == _fields(msg)


def _fields(msg: object) -> object:
    if hasattr(msg, "get_fields_and_field_types"):
        return {k: _fields(getattr(msg, k)) for k in msg.get_fields_and_field_types()}
    if isinstance(msg, float) and math.isnan(msg):
        return "nan"
    if isinstance(msg, float):
        return struct.pack("<d", msg)
    return list(msg) if hasattr(msg, "__len__") and not isinstance(msg, str) else msg


def test_telemetry_and_clock_encoders_match_rclpy_serialization() -> None:

    clock_t, point_t, pose_t, battery_t = (topics.msg_class(t) for t in (
        topics.CLOCK_TYPE, topics.POINT_STAMPED, topics.POSE_STAMPED, topics.BATTERY_STATE))
    rnd = random.Random(7)
    for _ in range(200):
        ns = rnd.randrange(0, 2**52)
        sec, nsec = divmod(ns, 1_000_000_000)
        frame_id = rnd.choice(["cell", "", "a", "abcde", "a_longer_frame"])
        x, y, z, yaw = (rnd.uniform(-500, 500) for _ in range(4))

        m = clock_t()
        m.clock.sec, m.clock.nanosec = sec, nsec
        assert _same(codec.encode_clock(ns), m)

        m = point_t()
        m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = sec, nsec, frame_id
        m.point.x, m.point.y, m.point.z = x, y, z
        assert _same(codec.encode_point_stamped(ns, frame_id, x, y, z), m)

        m = pose_t()
        m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = sec, nsec, frame_id
        m.pose.position.x, m.pose.position.y, m.pose.position.z = x, y, z
        m.pose.orientation.z, m.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        assert _same(codec.encode_pose_stamped(ns, frame_id, x, y, z, yaw), m)

        percentage = rnd.choice([0.0, 1.0, rnd.random()])
        location = rnd.choice(["uav", "", "bay_7"])
        present = rnd.random() < 0.5
        m = battery_t()
        m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = sec, nsec, frame_id
        m.voltage = m.temperature = m.current = m.charge = m.capacity = math.nan
        m.design_capacity = math.nan
        m.percentage = struct.unpack("<f", struct.pack("<f", percentage))[0]  # float32
        m.power_supply_status = codec.POWER_SUPPLY_STATUS_DISCHARGING
        m.power_supply_health = (codec.POWER_SUPPLY_HEALTH_GOOD if percentage > 0
                                 else codec.POWER_SUPPLY_HEALTH_DEAD)
        m.power_supply_technology = codec.POWER_SUPPLY_TECHNOLOGY_LIPO
        m.present = present
        m.location = location
        ours = codec.encode_battery_state(ns, frame_id, percentage, present, location)
        assert _same(ours, m)
