"""The launcher's clean-up of Fast DDS shared-memory files and its choice of a free domain,
on real files, locks and sockets."""

from __future__ import annotations

import fcntl
import socket
from pathlib import Path

import pytest

from unvail.system.dds import clean_shm, domain_in_use, shm_files, shm_leftovers


def test_only_new_unused_files_are_removed(tmp_path: Path) -> None:
    # GIVEN a file that was there before, and new ones: a port left without its lock file (as
    # Fast DDS leaves them on a clean exit), a segment with a free lock, one with a held lock
    old = tmp_path / "fastrtps_port7400"
    old.write_bytes(b"x")
    before = shm_files(tmp_path)
    for name in ("fastrtps_port7411", "sem.fastrtps_port7411_mutex", "fastrtps_0123456789abcdef",
                 "fastrtps_0123456789abcdef_el", "fastrtps_fedcba9876543210",
                 "fastrtps_fedcba9876543210_el", "unrelated_file"):
        (tmp_path / name).write_bytes(b"x")
    with open(tmp_path / "fastrtps_fedcba9876543210_el", "ab") as held:
        fcntl.flock(held, fcntl.LOCK_EX)  # a live participant holds this segment
        # WHEN the leftovers are cleaned
        assert "fastrtps_fedcba9876543210" not in shm_leftovers(before, tmp_path)
        done = clean_shm(before, tmp_path)
    # THEN the new unused ones are gone; the old file, the held segment and others stay, and
    # the held segment is named as kept in use
    assert sorted(done.removed) == ["fastrtps_0123456789abcdef", "fastrtps_0123456789abcdef_el",
                                    "fastrtps_port7411", "sem.fastrtps_port7411_mutex"]
    assert done.kept == ("fastrtps_fedcba9876543210", "fastrtps_fedcba9876543210_el")
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "fastrtps_fedcba9876543210", "fastrtps_fedcba9876543210_el", "fastrtps_port7400",
        "unrelated_file"]


def test_a_domain_with_a_bound_port_is_in_use() -> None:
    # GIVEN a UDP socket bound to a port of some domain's range (7400 + 250 d + offset)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for domain in range(150, 230):
            try:
                s.bind(("127.0.0.1", 7400 + 250 * domain + 17))
            except OSError:
                continue
            break
        # THEN that domain counts as in use
        assert domain_in_use(domain)


def test_the_domain_id_follows_the_ros_conventions() -> None:
    from unvail.system.dds import choose_domain_id
    from unvail.system.errors import LaunchError

    # --domain-id wins over the environment
    assert choose_domain_id(7, {"ROS_DOMAIN_ID": "83"}) == (7, "--domain-id")
    # a ROS_DOMAIN_ID set in the environment is used, not replaced by a free one
    assert choose_domain_id(None, {"ROS_DOMAIN_ID": "83"})[0] == 83
    # neither: one no process on this host uses
    free, why = choose_domain_id(None, {})
    assert 1 <= free <= 101 and "no process" in why
    for bad in ("abc", "233", "-1"):
        with pytest.raises(LaunchError, match=r"ROS_DOMAIN_ID=.* in the environment is invalid"):
            choose_domain_id(None, {"ROS_DOMAIN_ID": bad})
    with pytest.raises(LaunchError, match="--domain-id 300 is invalid"):
        choose_domain_id(300, {})
