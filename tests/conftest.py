"""Shared fixtures: the repository root, a ROS domain of its own per test, one colcon build.

ROS isolation follows /work/shared/ROS_NOTES.md: every test that touches DDS asks for
``ros_domain_id`` (a domain no other test of this session uses at the same time) and builds
its own ``rclpy.Context``. ``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF`` keeps a test's traffic inside
its process; tests that start other processes use ``colcon_env``, which opens discovery to
localhost for them while the domain id keeps them apart from everyone else.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


# Domain ids 0..232 work; 0 is everyone's default and ids above 101 put ports in the
# ephemeral range (ROS_NOTES), so tests draw from 1..100.
DOMAIN_ID_FIRST = 1
DOMAIN_ID_LAST = 100

COLCON_TIMEOUT_S = 600

_domain_counter = itertools.count()


def _xdist_worker() -> tuple[int, int]:
    """(index, count) of this pytest-xdist worker; (0, 1) without xdist."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or "1")
    index = int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else 0
    return index, max(count, 1)


def next_ros_domain_id() -> int:
    """A fresh domain id in 1..100: each xdist worker cycles through its own block of ids.

    Ids repeat only after a worker has used its whole block, by which time the tests that
    held them are over; two workers never share an id.
    """
    index, count = _xdist_worker()
    span = DOMAIN_ID_LAST - DOMAIN_ID_FIRST + 1
    block = max(1, span // count)
    offset = (index * block) % span
    return DOMAIN_ID_FIRST + offset + next(_domain_counter) % block


@pytest.fixture(scope="session", autouse=True)
def _no_fast_dds_leftovers() -> Iterator[None]:
    """Tests that kill node processes (and Fast DDS even on a clean exit) leave shared-memory
    files in /dev/shm; at the end of the session remove the ones this session created that no
    live process maps or locks (``unvail.system.dds``, as ``unvail launch`` does)."""
    from unvail.system.dds import clean_shm, shm_files

    before = shm_files()
    yield
    clean_shm(before)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository root (the folder with pyproject.toml)."""
    return REPO_ROOT


@pytest.fixture
def tiny_config(tmp_path: Path, repo_root: Path) -> Path:
    """The paper and new-rates parameter files with frames of 100 events, in ``tmp_path``;
    returns the paper's."""
    for name in ("paper", "new_rates_1", "new_rates_2"):
        text = (repo_root / "config" / f"{name}.yaml").read_text()
        text = text.replace("events_per_frame: 1000", "events_per_frame: 100")
        (tmp_path / f"{name}.yaml").write_text(text)
    return tmp_path / "paper.yaml"


@pytest.fixture
def ros_domain_id(monkeypatch: pytest.MonkeyPatch) -> int:
    """Give this test its own ROS_DOMAIN_ID (set in os.environ until the test ends).

    Also sets ROS_AUTOMATIC_DISCOVERY_RANGE=OFF, so participants only find each other inside
    this process. Create the test's ``rclpy.Context`` after requesting this fixture: rcl reads
    both variables when a context is initialised.
    """
    domain_id = next_ros_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    return domain_id



@pytest.fixture
def context(ros_domain_id: int) -> Iterator[object]:
    """A private ``rclpy.Context`` on this test's own ROS domain, shut down at the end."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)

@pytest.fixture(scope="session")
def colcon_install(tmp_path_factory: pytest.TempPathFactory, repo_root: Path) -> Path:
    """Build src/ with ``colcon build`` once per session; return the install base.

    The layout is colcon's default (isolated): ``<install>/<pkg>/lib/<pkg>/<executable>`` is
    what ``ros2 run <pkg> <executable>`` starts on a full ROS install. The build uses the
    Python that runs the tests, so the executables' shebang is that (venv) Python. colcon's
    output goes to ``colcon_build.log`` beside the install; a failure shows its tail.
    """
    from unvail.system.colcon import ColconError, build_install

    base = tmp_path_factory.mktemp("colcon")
    try:
        return build_install(repo_root / "src", base, timeout=COLCON_TIMEOUT_S)
    except ColconError as err:
        pytest.fail(str(err))


@pytest.fixture
def colcon_env(colcon_install: Path, ros_domain_id: int,
               tmp_path_factory: pytest.TempPathFactory) -> Callable[..., dict[str, str]]:
    """Return ``make_env(**overrides)``: an environment for running the colcon-built
    executables as separate processes, like a shell that sourced ``install/setup.bash``.

    It puts every package's site-packages on PYTHONPATH (ahead of the venv's editable
    install) and its prefix on AMENT_PREFIX_PATH, keeps this test's ROS_DOMAIN_ID and sets
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST so the processes find each other. A test that
    joins their graph from its own process must set LOCALHOST too before creating its
    Context. ``make_env`` reads os.environ when called, so call it inside the test.

    ``make_env(transport="udp")``: the transports ``unvail launch`` gives its nodes by
    default (UDP on the loopback only, no shared memory: ``unvail.system.dds.choose_transport``)
    for tests that kill or stop a node and start it again.
    """
    from unvail.system.colcon import install_env
    from unvail.system.dds import apply_settings, choose_transport

    def make_env(transport: str | None = None, **overrides: str) -> dict[str, str]:
        env = install_env(colcon_install)
        env["ROS_DOMAIN_ID"] = str(ros_domain_id)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        if transport is not None:
            profile = tmp_path_factory.getbasetemp() / "fastdds_profile.xml"
            apply_settings(env, choose_transport(transport, dict(env), {}, profile)[0])
        env.update(overrides)
        return env

    return make_env
