"""ament_python build script of ``unvail``; its metadata comes from package.xml."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "unvail"
HERE = Path(__file__).resolve().parent
MANIFEST = ET.parse(HERE / "package.xml").getroot()

# The ROS parameter files live in the repository's top-level config/ folder (shared with the
# in-process runner); install them as share/unvail/config/*.yaml. Paths must be relative to
# this folder, which is where colcon and pip run setup.py from.
CONFIG_FILES = sorted(
    os.path.relpath(path, HERE) for path in (HERE.parent.parent / "config").glob("*.yaml")
)

setup(
    name=PACKAGE,
    version=MANIFEST.findtext("version"),
    packages=find_packages(exclude=["test", "test.*"]),
    package_data={PACKAGE: ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        ("share/unvail/config", CONFIG_FILES),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer=MANIFEST.findtext("maintainer"),
    maintainer_email=MANIFEST.find("maintainer").get("email"),
    description=" ".join(MANIFEST.findtext("description").split()),
    license=MANIFEST.findtext("license"),
    entry_points={"console_scripts": [
        "recorder_node = unvail.bags.recorder_node:main",
        "foxglove_node = unvail.live.foxglove_bridge:main",
        "unvail = unvail.cli:main",
    ]},
)
