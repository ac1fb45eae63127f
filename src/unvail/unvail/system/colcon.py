"""The colcon-built executables of this project: build them, find them, run them.

``ros2 run <pkg> <exe>`` starts ``<prefix>/lib/<pkg>/<exe>`` of a colcon install (the prefix
found through the ament index, ``AMENT_PREFIX_PATH``). Neither ``ros2`` nor ``launch`` can be
installed here, so ``unvail launch`` and the tests start those very files themselves, in an
environment like a shell that sourced ``install/setup.bash``: ``install_env``.

``build_install`` runs ``colcon build --base-paths src`` (colcon's default isolated layout,
the Python running this code in the executables' shebang); ``cached_install`` keeps one build
per content of ``src/`` under the user's cache folder, so a launch after an edit rebuilds and
one without an edit does not.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path

from unvail_model.errors import UnvailError

__all__ = [
    "ColconError",
    "ROS_PACKAGES",
    "EXECUTABLES",
    "SOURCE_ROOT",
    "build_install",
    "cached_install",
    "source_digest",
    "executable",
    "install_env",
    "find_sourced",
]

#: The ament_python packages under src/, in dependency order.
ROS_PACKAGES = (
    "unvail_model",
    "unvail_ros",
    "unvail_policy",
    "unvail_ue",
    "unvail_bs",
    "unvail_uav",
    "unvail_teleop",
    "unvail",
)

#: The node executables ``unvail launch`` starts: name -> package.
EXECUTABLES = {
    "ue_node": "unvail_ue",
    "uav_node": "unvail_uav",
    "bs_node": "unvail_bs",
    "recorder_node": "unvail",
    "foxglove_node": "unvail",
}

#: ``src/`` of the checkout this module belongs to (absent in a colcon install of it).
SOURCE_ROOT = Path(__file__).resolve().parents[3]

BUILD_TIMEOUT_S = 600
LOG_TAIL_LINES = 60
_KEPT_BUILDS = 3
_STALE_S = 3600.0


class ColconError(UnvailError):
    """colcon is missing, its build failed, or no install holds the node executables."""


def _log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    text = path.read_text(errors="replace").splitlines() if path.exists() else []
    return "\n".join(text[-lines:])


def build_install(src: Path, base: Path, *, timeout: float = BUILD_TIMEOUT_S) -> Path:
    """``colcon build`` of ``src`` with its build, install and log folders under ``base``;
    returns the install base. colcon's output goes to ``base/colcon_build.log``; a failure
    raises ``ColconError`` with its tail.

    A developer's ``~/.colcon`` defaults and sourced underlays are ignored, so the result
    depends on ``src`` and the running Python only.
    """
    python_bin = Path(sys.executable).parent
    colcon = python_bin / "colcon"
    if not colcon.exists():
        found = shutil.which("colcon")
        if found is None:
            raise ColconError(f"colcon is not installed next to {sys.executable} nor on PATH; "
                              "install colcon-common-extensions (it is in requirements.txt)")
        colcon = Path(found)
    base.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env["PATH"] = f"{python_bin}{os.pathsep}{env.get('PATH', '')}"
    env["COLCON_HOME"] = str(base / "colcon_home")
    for underlay in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        env.pop(underlay, None)
    install = base / "install"
    log_file = base / "colcon_build.log"
    command = [
        str(colcon), "--log-base", str(base / "log"),
        "build",
        "--base-paths", str(src),
        "--build-base", str(base / "build"),
        "--install-base", str(install),
        "--parallel-workers", "2",
        "--event-handlers", "console_cohesion-", "console_direct-", "console_start_end-",
        "console_stderr+", "status-", "summary+", "desktop_notification-", "terminal_title-",
    ]
    with log_file.open("w") as out:
        try:
            result = subprocess.run(command, cwd=base, env=env, stdin=subprocess.DEVNULL,
                                    stdout=out, stderr=subprocess.STDOUT, timeout=timeout,
                                    check=False)
        except subprocess.TimeoutExpired as err:
            raise ColconError(f"colcon build did not finish in {timeout:.0f} s; last lines "
                              f"of {log_file}:\n{_log_tail(log_file)}") from err
    if result.returncode != 0:
        raise ColconError(f"colcon build failed (exit {result.returncode}); per-package logs "
                          f"in {base / 'log'}; last lines of {log_file}:\n{_log_tail(log_file)}")
    return install


def source_digest(src: Path) -> str:
    """A digest of every file under ``src`` that a build reads (paths and contents;
    caches, bytecode and build outputs excluded) and of the running Python."""
    h = hashlib.sha256(sys.executable.encode())
    h.update(_tree_digest(src))
    config = src.parent / "config"  # installed as share/unvail/config (src/unvail/setup.py)
    if config.is_dir():
        h.update(_tree_digest(config))
    return h.hexdigest()[:16]


def _tree_digest(src: Path) -> bytes:
    h = hashlib.sha256()
    skip_dirs = {"__pycache__", "build", "install", "log", ".pytest_cache", ".ruff_cache"}
    for root, dirs, files in os.walk(src):
        dirs[:] = sorted(d for d in dirs if d not in skip_dirs and not d.endswith(".egg-info"))
        for name in sorted(files):
            if name.endswith((".pyc", ".pyo")):
                continue
            path = Path(root) / name
            h.update(str(path.relative_to(src)).encode() + b"\0")
            with contextlib.suppress(OSError):
                h.update(path.read_bytes())
            h.update(b"\0")
    return h.digest()


def _cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "unvail" / "colcon"


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def cached_install(src: Path = SOURCE_ROOT, cache: Path | None = None,
                   *, log: bool = True) -> Path:
    """The install base of a colcon build of ``src``'s current content: built into
    ``cache/<digest>`` on first use (a lock keeps concurrent launches from building twice),
    reused while ``src`` is unchanged. Builds beyond the last few, unused for an hour, are
    removed."""
    root = cache if cache is not None else _cache_root()
    digest = source_digest(src)
    base = root / digest
    done = base / "BUILD_OK"
    with _locked(root / f"{digest}.lock"):
        if not done.exists():
            if base.exists():
                shutil.rmtree(base)
            if log:
                print(f"building the ROS packages of {src} with colcon into {base} ...",
                      file=sys.stderr, flush=True)
            build_install(src, base)
            done.write_text(f"{src}\n")
        os.utime(done)
    _prune(root, keep=digest)
    return base / "install"


def _prune(root: Path, keep: str) -> None:
    """Remove builds beyond the newest few that no launch used for an hour (a launch that
    runs may still need its build to restart a node)."""
    import time

    def used(p: Path) -> float:  # a build that never finished: when it was started
        return ((p / "BUILD_OK") if (p / "BUILD_OK").exists() else p).stat().st_mtime

    builds = sorted((p for p in root.iterdir() if p.is_dir() and p.name != keep),
                    key=used, reverse=True)
    stale = time.time() - _STALE_S
    for old in builds[_KEPT_BUILDS - 1:]:
        if used(old) > stale:
            continue
        with contextlib.suppress(OSError):
            with _locked(root / f"{old.name}.lock"):
                shutil.rmtree(old, ignore_errors=True)
            (root / f"{old.name}.lock").unlink()


def _exe_in(prefix_or_install: Path, pkg: str, name: str) -> Path | None:
    for path in (prefix_or_install / pkg / "lib" / pkg / name,   # isolated install base
                 prefix_or_install / "lib" / pkg / name):        # a prefix, merged install
        if os.access(path, os.X_OK) and path.is_file():
            return path
    return None


def executable(install: Path, name: str) -> Path:
    """``install/<pkg>/lib/<pkg>/<name>`` (``install/lib/<pkg>/<name>`` in a merged
    install), what ``ros2 run <pkg> <name>`` starts."""
    pkg = EXECUTABLES.get(name)
    if pkg is None:
        raise ColconError(f"unknown node executable {name!r}; known: {', '.join(EXECUTABLES)}")
    path = _exe_in(install, pkg, name)
    if path is None:
        raise ColconError(f"{install / pkg / 'lib' / pkg / name} is missing or not executable: "
                          f"{install} is not a colcon install of this project (build it with "
                          "`colcon build --base-paths src`)")
    return path


def find_sourced(env: Mapping[str, str] | None = None) -> dict[str, Path] | None:
    """Each node executable as ``ros2 run`` finds it: in the first prefix of
    ``AMENT_PREFIX_PATH`` (a shell that sourced ``install/setup.bash``) that has it; ``None``
    unless every one is found."""
    prefixes = (env if env is not None else os.environ).get("AMENT_PREFIX_PATH", "")
    found: dict[str, Path] = {}
    for name, pkg in EXECUTABLES.items():
        for prefix in filter(None, prefixes.split(os.pathsep)):
            path = Path(prefix) / "lib" / pkg / name
            if os.access(path, os.X_OK) and path.is_file():
                found[name] = path
                break
        else:
            return None
    return found


def install_env(install: Path, base: Mapping[str, str] | None = None,
                **overrides: str) -> dict[str, str]:
    """An environment for the executables of ``install``, like a shell that sourced its
    ``setup.bash``: every package's site-packages first on ``PYTHONPATH`` (ahead of an
    editable install of the same packages), every package prefix on ``AMENT_PREFIX_PATH``
    (the packages of ``ROS_PACKAGES`` and any other package of the install)."""
    env = dict(os.environ if base is None else base)
    known = [install / name for name in reversed(ROS_PACKAGES)]
    others = sorted(p for p in install.iterdir() if p.is_dir() and p not in known
                    and (p / "share" / "ament_index").is_dir()) if install.is_dir() else []
    prefixes = [*others, *(p for p in known if p.is_dir())]
    site_dirs = [str(path) for prefix in prefixes
                 for path in sorted((prefix / "lib").glob("python3*/site-packages"))]
    old_pythonpath = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join(site_dirs + old_pythonpath)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(str(p) for p in prefixes)
    env.update(overrides)
    return env
