"""Bag files: which ``.mcap`` files a bag is, and the scenario it carries.

The scenario travels in the bag's ``custom_data`` (``metadata.yaml``, and the ``rosbag2``
metadata record inside the ``.mcap``): key ``unvail.scenario``, the scenario's ROS parameters as
JSON; beside it the engine that wrote the bag, this project's version and the telemetry period.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from unvail_model import __version__
from unvail_model.config import ScenarioConfig, scenario_from_parameters
from unvail_model.errors import UnvailError

from .errors import BagError, BagReadError
from .mcap import McapSummary

__all__ = ["SCENARIO_KEY", "VERSION_KEY", "ENGINE_KEY", "TELEMETRY_PERIOD_KEY", "RECORDING_KEY",
           "bag_custom_data", "recording_groups", "scenario_from_custom_data", "bag_files",
           "bag_custom_data_of"]

SCENARIO_KEY = "unvail.scenario"
VERSION_KEY = "unvail.version"
ENGINE_KEY = "unvail.engine"
TELEMETRY_PERIOD_KEY = "unvail.telemetry_period"
#: Bags that carry the same value here are one recording (a recorder that was restarted went
#: on in a new bag): a data set keeps each run's last attempt across them, each record once.
RECORDING_KEY = "unvail.recording"


# -- custom data ----------------------------------------------------------------------------------

def bag_custom_data(scenario: ScenarioConfig, *, engine: str,
                    telemetry_period: int | None = None,
                    recording: str | None = None) -> dict[str, str]:
    """The ``custom_data`` of a bag: the scenario (JSON of its ROS parameters), the engine that
    wrote it and this project's version. ``custom_data`` is rosbag2's own place for it:
    ``ros2 bag info`` shows it, readers get it without decoding a topic."""
    out = {SCENARIO_KEY: json.dumps(scenario.to_parameters(), sort_keys=True),
           VERSION_KEY: __version__, ENGINE_KEY: engine}
    if telemetry_period is not None:
        out[TELEMETRY_PERIOD_KEY] = str(telemetry_period)
    if recording:
        out[RECORDING_KEY] = recording
    return out


def recording_groups(custom_data: Sequence[Mapping[str, str]]) -> list[list[int]]:
    """Indices of bags by recording: bags whose ``custom_data`` name the same recording (a
    recorder restarted into a new bag) form one group, in the order given; every other bag is
    a group of its own."""
    groups: list[list[int]] = []
    by_name: dict[str, list[int]] = {}
    for i, data in enumerate(custom_data):
        name = data.get(RECORDING_KEY, "")
        if name and name in by_name:
            by_name[name].append(i)
            continue
        groups.append([i])
        if name:
            by_name[name] = groups[-1]
    return groups


def scenario_from_custom_data(custom_data: Mapping[str, str] | None,
                              where: str) -> ScenarioConfig | None:
    """The scenario a bag recorded, or ``None`` if it has none (a foreign bag)."""
    if not custom_data or SCENARIO_KEY not in custom_data:
        return None
    try:
        params = json.loads(custom_data[SCENARIO_KEY])
        return scenario_from_parameters(params)
    except (ValueError, TypeError, UnvailError) as err:
        raise BagError(f"{where}: custom_data '{SCENARIO_KEY}' is not a valid scenario: "
                       f"{err}") from err



# -- bags -----------------------------------------------------------------------------------------

def bag_files(bag: str | Path) -> list[Path]:
    """The ``.mcap`` files of a bag: a rosbag2 folder (``metadata.yaml`` lists them) or one
    ``.mcap`` file."""
    p = Path(bag)
    if not p.exists():
        raise BagReadError(f"bag {p} does not exist; give a bag folder (with metadata.yaml) "
                           "or an .mcap file")
    if p.is_file():
        return [p]
    meta = p / "metadata.yaml"
    if meta.is_file():
        info = _metadata_yaml(meta)
        storage = info.get("storage_identifier", "mcap")
        if storage != "mcap":
            raise BagReadError(f"bag {p} uses storage {storage!r}; only MCAP bags are read "
                               "(record with unvail, or `ros2 bag record -s mcap`)")
        names = info.get("relative_file_paths") or []
        files = [p / str(n) for n in names]
        missing = [f for f in files if not f.is_file()]
        if missing:
            raise BagReadError(f"bag {p}: metadata.yaml lists {missing[0].name}, which is "
                               "missing")
        if files:
            return files
    files = sorted(p.glob("*.mcap"))
    if not files:
        raise BagReadError(f"bag folder {p} has no .mcap file"
                           + ("" if meta.is_file() else " and no metadata.yaml"))
    return files


def _yaml_load(text: str) -> Any:
    """``yaml.safe_load`` with libyaml's parser when present (a bag's metadata.yaml takes
    ~0.5 s with the pure-Python one, longer than converting 200 000 messages)."""
    import yaml

    return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def _metadata_yaml(path: Path) -> dict[str, Any]:
    import yaml

    try:
        doc = _yaml_load(path.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError("not a mapping")
        return info
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
        raise BagReadError(f"{path} is not a rosbag2 metadata.yaml ({err})") from err


def bag_custom_data_of(bag: str | Path, summaries: Sequence[McapSummary] = ()) -> dict[str, str]:
    """A bag's ``custom_data``: from ``metadata.yaml``, else from the ``rosbag2`` metadata
    record inside its first ``.mcap`` (rosbag2 writes the same YAML there)."""
    import yaml

    p = Path(bag)
    meta = p / "metadata.yaml"
    if p.is_dir() and meta.is_file():
        return {str(k): str(v) for k, v in
                (_metadata_yaml(meta).get("custom_data") or {}).items()}
    for s in summaries:
        text = s.metadata.get("rosbag2", {}).get("serialized_metadata")
        if text:
            try:
                info = _yaml_load(text) or {}
                data = info.get("custom_data") or {}
            except (yaml.YAMLError, AttributeError) as err:
                raise BagReadError(f"{s.path}: its rosbag2 metadata record is not YAML "
                                   f"({err})") from err
            return {str(k): str(v) for k, v in data.items()}
    return {}
