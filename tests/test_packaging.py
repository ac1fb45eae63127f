"""Packaging: package.xml manifests, pinned requirements, the editable install, colcon build.

The colcon tests check what ``ros2 run`` relies on (executables under lib/<pkg>, ament index
markers, installed share files); tests/test_graph*.py start those executables.
"""

from __future__ import annotations

import ast
import configparser
import importlib.metadata
import importlib.util
import os
import re
import subprocess
import sys
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

REPO_ROOT = Path(__file__).resolve().parents[1]
ROS_PACKAGES = (  # same order as in conftest.py
    "unvail_model", "unvail_ros", "unvail_policy", "unvail_ue", "unvail_bs", "unvail_uav",
    "unvail_teleop", "unvail",
)

# (package, executable, "module:function") — what `ros2 run <package> <executable>` starts.
EXECUTABLES = (
    ("unvail_ue", "ue_node", "unvail_ue.ue_node:main"),
    ("unvail_bs", "bs_node", "unvail_bs.bs_node:main"),
    ("unvail_uav", "uav_node", "unvail_uav.uav_node:main"),
    ("unvail_teleop", "teleop_node", "unvail_teleop.teleop_node:main"),
    ("unvail", "recorder_node", "unvail.bags.recorder_node:main"),
    ("unvail", "foxglove_node", "unvail.live.foxglove_bridge:main"),
    ("unvail", "unvail", "unvail.cli:main"),
)

# Imported module -> rosdep key, for modules whose key is not the module's own name.
ROSDEP_KEYS = {
    "numpy": "python3-numpy",
    "yaml": "python3-yaml",
    "torch": "python3-torch",
    "matplotlib": "python3-matplotlib",
    "tqdm": "python3-tqdm",
    "packaging": "python3-packaging",
}
# ROS packages whose rosdep key is the module name.
ROS_MODULES = {"rclpy", "ament_index_python", "rosidl_runtime_py", "launch", "launch_ros"}
# Imported module -> pip distribution, for run dependencies that have no rosdep key; these
# must be pinned in requirements.txt instead (package.xml says so in a comment).
PIP_ONLY = {
    "rosbags": "rosbags",
    "mcap": "mcap",
    "mcap_ros2": "mcap-ros2-support",
    "lz4": "lz4",
    "backports": "backports.zstd",
    "gymnasium": "gymnasium",
    "foxglove": "foxglove-sdk",
}
# Imported module -> pip distribution, for optional extras (imported lazily, with an error
# that names the extra): pinned in requirements-<extra>.txt and listed in pyproject's
# [project.optional-dependencies], not required by package.xml (which says so in a comment).
OPTIONAL_EXTRAS = {
    "ray": "ray",   # unvail sweep --backend ray; requirements-ray.txt
    "stable_baselines3": "stable-baselines3",   # the PPO baseline; requirements-rl.txt
}
# Standard-library modules of newer Pythons, imported with a fallback (compression.zstd: 3.14).
NEWER_STDLIB = {"compression"}
# "pkg/msg/Name" strings: message types loaded by name (unvail_ros.topics.msg_class).
MSGTYPE = re.compile(r"^([a-z][a-z0-9_]*)/(?:msg|srv|action)/[A-Z][A-Za-z0-9]*$")


def _manifest(package: str) -> ET.Element:
    return ET.parse(REPO_ROOT / "src" / package / "package.xml").getroot()


def _exec_depends(package: str) -> set[str]:
    root = _manifest(package)
    return {e.text.strip() for tag in ("exec_depend", "depend") for e in root.iter(tag) if e.text}


def _pyproject() -> dict:
    return tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())


def _pins(file: str = "requirements.txt") -> dict[str, Requirement]:
    """``file`` as {canonical name: requirement}; every line must be one ``==`` pin."""
    pins: dict[str, Requirement] = {}
    for number, line in enumerate((REPO_ROOT / file).read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        requirement = Requirement(line)
        specs = list(requirement.specifier)
        assert len(specs) == 1 and specs[0].operator == "==", (
            f"{file}:{number}: {line!r} is not an exact `name==version` pin"
        )
        name = canonicalize_name(requirement.name)
        assert name not in pins, f"{file}:{number}: {requirement.name} pinned twice"
        pins[name] = requirement
    return pins


def _pinned_version(requirement: Requirement) -> Version:
    return Version(next(iter(requirement.specifier)).version)


def _extra_problems(module: str) -> list[str]:
    """What is missing for the optional extra that provides ``module`` (OPTIONAL_EXTRAS)."""
    dist = canonicalize_name(OPTIONAL_EXTRAS[module])
    extras = {extra: [Requirement(line) for line in lines] for extra, lines
              in _pyproject()["project"]["optional-dependencies"].items()}
    listed = [(extra, r) for extra, rs in extras.items() for r in rs
              if canonicalize_name(r.name) == dist]
    if not listed:
        return [f"list {OPTIONAL_EXTRAS[module]} in pyproject.toml "
                "[project.optional-dependencies]"]
    problems = []
    for extra, requirement in listed:
        file = f"requirements-{extra}.txt"
        pins = _pins(file) if (REPO_ROOT / file).is_file() else {}
        if dist not in pins:
            problems.append(f"pin {OPTIONAL_EXTRAS[module]} in {file} (the {extra} extra)")
        elif not requirement.specifier.contains(_pinned_version(pins[dist]), prereleases=True):
            problems.append(f"pyproject's {extra} extra wants {requirement} but {file} pins "
                            f"{pins[dist]}")
    return problems


def _imports_of(package: str) -> Iterator[tuple[str, Path, int]]:
    """(top-level module, file, line) for every absolute import and message-type string."""
    for path in sorted((REPO_ROOT / "src" / package / package).rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    yield alias.name.split(".")[0], path, node.lineno
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                yield node.module.split(".")[0], path, node.lineno
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                match = MSGTYPE.match(node.value)
                if match:
                    yield match.group(1), path, node.lineno


# --- manifests and requirements (no build needed) -------------------------------------------


@pytest.mark.parametrize("package", ROS_PACKAGES)
def test_package_xml_is_format_3_ament_python(package: str) -> None:
    root = _manifest(package)
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == package
    assert root.findtext("version") == _pyproject()["project"]["version"], (
        f"src/{package}/package.xml <version> differs from pyproject.toml [project].version"
    )
    assert root.findtext("export/build_type") == "ament_python"
    assert [e.text for e in root.iter("buildtool_depend")] == ["ament_python"]
    assert "python3-pytest" in {e.text for e in root.iter("test_depend")}
    assert root.find("maintainer").get("email") and root.findtext("license")


@pytest.mark.parametrize("package", ROS_PACKAGES)
def test_ament_python_layout(package: str) -> None:
    source = REPO_ROOT / "src" / package
    assert (source / "resource" / package).is_file(), "ament index marker missing"
    assert (source / package / "__init__.py").is_file()
    config = configparser.ConfigParser()
    config.read(source / "setup.cfg")
    assert config["develop"]["script_dir"] == f"$base/lib/{package}"
    assert config["install"]["install_scripts"] == f"$base/lib/{package}"


def test_unvail_model_stays_free_of_ros() -> None:
    assert _exec_depends("unvail_model") == {"python3-numpy", "python3-yaml"}


@pytest.mark.parametrize("package", ROS_PACKAGES)
def test_package_xml_declares_what_the_code_imports(package: str) -> None:
    declared = _exec_depends(package)
    pins = _pins()
    problems = []
    for module, path, line in _imports_of(package):
        where = f"{path.relative_to(REPO_ROOT)}:{line}"
        if module in sys.stdlib_module_names or module in NEWER_STDLIB or module == package:
            continue
        if module in PIP_ONLY:
            if canonicalize_name(PIP_ONLY[module]) not in pins:
                problems.append(f"{where}: pin {PIP_ONLY[module]} in requirements.txt")
            continue
        if module in OPTIONAL_EXTRAS:
            problems += [f"{where}: {p}" for p in _extra_problems(module)]
            continue
        if module in ROSDEP_KEYS:
            key = ROSDEP_KEYS[module]
        elif (module in ROS_MODULES or module in ROS_PACKAGES
              or module.endswith(("_msgs", "_interfaces", "_srvs"))):
            key = module
        else:
            problems.append(
                f"{where}: unknown import {module!r}; add its rosdep key to ROSDEP_KEYS "
                "(or PIP_ONLY, OPTIONAL_EXTRAS) in tests/test_packaging.py and to package.xml"
            )
            continue
        if key not in declared:
            problems.append(
                f"{where}: imports {module}; add <exec_depend>{key}</exec_depend> to "
                f"src/{package}/package.xml"
            )
    assert not problems, "\n".join(sorted(set(problems)))


@pytest.mark.parametrize("module", sorted(OPTIONAL_EXTRAS))
def test_optional_extras_are_pinned_and_listed(module: str) -> None:
    assert not _extra_problems(module), "\n".join(_extra_problems(module))
    dist = canonicalize_name(OPTIONAL_EXTRAS[module])
    assert dist not in _pins(), f"{dist} is an optional extra: pin it in its requirements-*.txt"


def test_requirements_pin_everything_and_match_the_venv() -> None:
    pins = _pins()
    torch = pins["torch"]
    assert _pinned_version(torch).local == "cpu", "pin the CPU build: torch==<version>+cpu"
    drift = []
    for name, requirement in pins.items():
        try:
            installed = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            drift.append(f"{requirement} is not installed")
            continue
        if Version(installed) != _pinned_version(requirement):
            drift.append(f"{requirement} but {installed} is installed")
    assert not drift, "venv differs from requirements.txt (run `make .venv`):\n" + "\n".join(
        drift
    )


def test_pyproject_dependencies_are_satisfied_by_the_pins() -> None:
    pins = _pins()
    project = _pyproject()["project"]
    wanted = project["dependencies"] + project["optional-dependencies"]["dev"]
    for line in wanted:
        requirement = Requirement(line)
        name = canonicalize_name(requirement.name)
        assert name in pins, f"pyproject dependency {line!r} is not pinned in requirements.txt"
        assert requirement.specifier.contains(_pinned_version(pins[name]), prereleases=True), (
            f"pyproject wants {line!r} but requirements.txt pins {pins[name]}"
        )
        assert requirement.extras <= pins[name].extras, f"{pins[name]} lacks {line!r}'s extras"
    assert any(Requirement(line).name == "torch" and str(Requirement(line).specifier)
               == "==2.13.0" for line in project["dependencies"]), "torch must stay pinned"


@pytest.mark.parametrize(("package", "executable", "target"), EXECUTABLES)
def test_entry_point_targets_exist(package: str, executable: str, target: str) -> None:
    module, function = target.split(":")
    path = REPO_ROOT / "src" / package / Path(*module.split(".")).with_suffix(".py")
    assert path.is_file(), f"{executable} points to {target}, but {path} does not exist"
    tree = ast.parse(path.read_text())
    names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert function in names, f"{path} defines no top-level {function}() for {executable}"


# --- the editable install (pip install -e .) --------------------------------------------------


def test_editable_install_exposes_the_unvail_console_script() -> None:
    scripts = importlib.metadata.entry_points(group="console_scripts", name="unvail")
    targets = {(ep.value, ep.dist.name if ep.dist else None) for ep in scripts}
    assert ("unvail.cli:main", "unvail-ros") in targets, (
        f"no `unvail = unvail.cli:main` from distribution unvail-ros in {targets}; "
        "run `make .venv` (pip install -e . --no-deps)"
    )


@pytest.mark.parametrize("package", ROS_PACKAGES)
def test_editable_install_imports_from_src(package: str) -> None:
    spec = importlib.util.find_spec(package)
    assert spec is not None and spec.origin is not None, f"{package} is not importable"
    expected = REPO_ROOT / "src" / package / package / "__init__.py"
    assert Path(spec.origin).resolve() == expected.resolve()


def test_ros_domain_id_fixture_isolates(ros_domain_id: int) -> None:
    assert 1 <= ros_domain_id <= 100
    assert os.environ["ROS_DOMAIN_ID"] == str(ros_domain_id)
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "OFF"


_seen_domain_ids: list[int] = []


@pytest.mark.parametrize("attempt", range(3))
def test_ros_domain_ids_differ_between_tests(ros_domain_id: int, attempt: int) -> None:
    assert ros_domain_id not in _seen_domain_ids
    _seen_domain_ids.append(ros_domain_id)


# --- colcon build ---------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(("package", "executable", "target"), EXECUTABLES)
def test_colcon_installs_executables_for_ros2_run(
    colcon_install: Path, package: str, executable: str, target: str
) -> None:
    path = colcon_install / package / "lib" / package / executable
    assert path.is_file(), f"{path} missing: `ros2 run {package} {executable}` would fail"
    assert os.access(path, os.X_OK), f"{path} is not executable"
    shebang = path.read_text().splitlines()[0]
    assert shebang.startswith("#!"), f"{path} has no shebang"
    interpreter = Path(shebang[2:].split()[0])
    assert interpreter.name.startswith("python")
    assert interpreter.parent.resolve() == (Path(sys.prefix) / "bin").resolve(), (
        f"{path} runs {interpreter}, not the test venv's python in {sys.prefix}/bin"
    )
    (egg_info,) = (colcon_install / package / "lib").glob(
        "python3*/site-packages/*.egg-info/entry_points.txt"
    )
    entry_points = configparser.ConfigParser()
    entry_points.read(egg_info)
    assert entry_points["console_scripts"][executable] == target


@pytest.mark.slow
def test_colcon_registers_every_package_in_the_ament_index(colcon_install: Path) -> None:
    for package in ROS_PACKAGES:
        prefix = colcon_install / package
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / package
        assert marker.is_file(), f"{package}: no ament index marker, ros2 run cannot find it"
        installed = ET.parse(prefix / "share" / package / "package.xml").getroot()
        assert installed.findtext("name") == package


@pytest.mark.slow
def test_colcon_installs_the_parameter_files(colcon_install: Path, repo_root: Path) -> None:
    sources = sorted((repo_root / "config").glob("*.yaml"))
    assert sources, "config/*.yaml is empty: the ROS parameter files are missing"
    share = colcon_install / "unvail" / "share" / "unvail" / "config"
    installed = sorted(share.glob("*.yaml"))
    assert [p.name for p in installed] == [p.name for p in sources]
    for source, copy in zip(sources, installed, strict=True):
        assert copy.read_bytes() == source.read_bytes()


@pytest.mark.slow
def test_colcon_env_imports_the_installed_packages(
    colcon_install: Path, colcon_env: Callable[..., dict[str, str]]
) -> None:
    code = (
        "import importlib, sys\n"
        f"for name in {list(ROS_PACKAGES)!r}:\n"
        "    print(importlib.import_module(name).__file__)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], env=colcon_env(), capture_output=True, text=True,
        timeout=120, check=False, stdin=subprocess.DEVNULL,
    )
    assert result.returncode == 0, result.stderr
    for line in result.stdout.split():
        assert Path(line).resolve().is_relative_to(colcon_install.resolve()), (
            f"{line} was imported instead of the colcon install under {colcon_install}"
        )
