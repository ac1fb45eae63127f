"""The scenario configuration: validation messages that name the parameter and its value, and
parameter files in the ROS layout (``<node>: ros__parameters:`` / ``/**:``)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import yaml

from unvail_model import (
    PAPER,
    ConfigError,
    ScenarioConfig,
    UnvailError,
    load_parameter_file,
    scenario_from_file,
)


def test_paper_scenario_is_specs() -> None:
    # GIVEN the defaults / THEN they are SPEC.md's paper scenario
    assert PAPER.ue_count == 5
    assert PAPER.arrival_rates == (3.0, 5.0, 10.0, 8.0, 7.0)
    assert PAPER.ue_sectors == (27, 5, 22, 10, 25)
    assert (PAPER.uav_start_sector, PAPER.sector_count, PAPER.queue_limit) == (11, 36, 200)
    assert (PAPER.packets_per_frame, PAPER.service_rate, PAPER.packet_length) == (220, 6.0,
                                                                                  100_000)
    assert (PAPER.events_per_frame, PAPER.frames, PAPER.runs) == (1000, 50, 10)
    assert (PAPER.start_time, PAPER.decision_delay) == (5.0, 0.015)
    assert (PAPER.transmission_energy, PAPER.move_energy, PAPER.switch_energy) == (0.005, 0.1,
                                                                                   1.0)
    assert (PAPER.battery_min, PAPER.battery_max) == (40_000.0, 50_000.0)
    assert (PAPER.overflow_margin, PAPER.service_threshold) == (40, 75)


@pytest.mark.parametrize(("changes", "parameter", "value"), [
    # a negative or zero rate
    ({"arrival_rates": (3.0, -1.0, 10.0, 8.0, 7.0)}, "arrival_rates[1]", "-1.0"),
    ({"arrival_rates": (3.0, 5.0, 0.0, 8.0, 7.0)}, "arrival_rates[2]", "0.0"),
    ({"arrival_rates": (float("nan"), 5.0, 10.0, 8.0, 7.0)}, "arrival_rates[0]", "nan"),
    # a queue limit below 1
    ({"queue_limit": 0}, "queue_limit", "0"),
    ({"queue_limit": -5}, "queue_limit", "-5"),
    # two UEs in one sector
    ({"ue_sectors": (27, 5, 27, 10, 25)}, "ue_sectors[2]", "27"),
    # a sector outside 0..35
    ({"ue_sectors": (27, 5, 36, 10, 25)}, "ue_sectors[2]", "36"),
    ({"ue_sectors": (-1, 5, 22, 10, 25)}, "ue_sectors[0]", "-1"),
    ({"uav_start_sector": 36}, "uav_start_sector", "36"),
    # a UE count that does not match the lists
    ({"ue_count": 4}, "arrival_rates", "[3.0, 5.0, 10.0, 8.0, 7.0]"),
    ({"ue_count": 3, "arrival_rates": (1.0, 2.0, 3.0)}, "ue_sectors", "[27, 5, 22, 10, 25]"),
    ({"arrival_rates": (1.0, 2.0)}, "arrival_rates", "[1.0, 2.0]"),
    # others
    ({"ue_count": 0}, "ue_count", "0"),
    ({"service_rate": 0.0}, "service_rate", "0.0"),
    ({"decision_delay": -0.1}, "decision_delay", "-0.1"),
    ({"battery_min": 60_000.0}, "battery_min", "60000.0"),
    ({"overflow_margin": 201}, "overflow_margin", "201"),
    ({"events_per_frame": 0}, "events_per_frame", "0"),
    ({"placement": "scattered"}, "placement", "'scattered'"),
])
def test_invalid_values_name_the_parameter_and_the_value(changes: dict[str, Any], parameter: str,
                                                         value: str) -> None:
    # GIVEN an invalid value / WHEN the scenario is built
    with pytest.raises(ConfigError) as err:
        PAPER.replace(**changes)
    # THEN the message names the parameter and the value, and says what is allowed
    message = str(err.value)
    assert f"'{parameter}' = {value}" in message, message
    assert re.search(r"allowed|needs|at most", message), message


def test_same_sector_message_names_both_ues() -> None:
    # GIVEN UEs 0 and 2 both in sector 27 / THEN the message names the UE already there
    with pytest.raises(ConfigError, match=r"UE 0 is already in sector 27"):
        PAPER.replace(ue_sectors=(27, 5, 27, 10, 25))


def test_config_errors_belong_to_the_project_hierarchy() -> None:
    # GIVEN an invalid scenario / THEN its error is an UnvailError and a ValueError
    with pytest.raises(UnvailError):
        PAPER.replace(queue_limit=0)
    with pytest.raises(ValueError):
        PAPER.replace(queue_limit=0)


def test_config_is_frozen_and_replace_validates() -> None:
    # GIVEN the paper scenario / THEN it cannot be changed in place
    with pytest.raises(AttributeError):
        PAPER.queue_limit = 5  # type: ignore[misc]
    # AND replace gives a validated copy with lists turned into tuples of the right type
    sc = PAPER.replace(ue_count=3, arrival_rates=[1, 2, 3], ue_sectors=[0, 1, 2])
    assert sc.arrival_rates == (1.0, 2.0, 3.0) and sc.ue_sectors == (0, 1, 2)
    assert PAPER.ue_count == 5


# -- parameter files -----------------------------------------------------------------------------
def _write(tmp_path: Path, text: str, name: str = "scenario.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_parameter_file_round_trip(tmp_path: Path) -> None:
    # GIVEN a ROS parameter file with the scenario under /** and a node section
    params = PAPER.replace(ue_count=3, arrival_rates=(1.0, 2.0, 3.0),
                           ue_sectors=(0, 12, 24)).to_parameters()
    del params["name"]
    doc = {"/**": {"ros__parameters": params}, "uav_node": {"ros__parameters": {"policy": "x"}}}
    path = _write(tmp_path, yaml.safe_dump(doc), "three.yaml")
    # WHEN it is read
    sections = load_parameter_file(path)
    sc = scenario_from_file(path)
    # THEN the sections and the scenario come back, named after the file (no name given)
    assert sections["uav_node"] == {"policy": "x"}
    assert sc == ScenarioConfig(**{**params, "arrival_rates": (1.0, 2.0, 3.0),
                                   "ue_sectors": (0, 12, 24)})
    assert sc.name == "three"
    # AND overrides win over the file
    assert scenario_from_file(path, seed=9).seed == 9
    # AND a name in the file is kept
    doc["/**"]["ros__parameters"]["name"] = "named"
    assert scenario_from_file(_write(tmp_path, yaml.safe_dump(doc), "x.yaml")).name == "named"


def test_ue_count_follows_the_rates_when_the_file_omits_it(tmp_path: Path) -> None:
    # GIVEN a file with 3 rates and 3 sectors but no ue_count
    path = _write(tmp_path, "/**:\n  ros__parameters:\n    arrival_rates: [1.0, 2.0, 3.0]\n"
                            "    ue_sectors: [1, 2, 3]\n")
    # THEN the scenario has 3 UEs
    assert scenario_from_file(path).ue_count == 3


def test_missing_file_names_the_path(tmp_path: Path) -> None:
    # GIVEN a path with no file / WHEN it is read / THEN the error names it
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match=re.escape(str(missing))):
        load_parameter_file(missing)
    with pytest.raises(ConfigError, match=r"nope\.yaml"):
        scenario_from_file(missing)


@pytest.mark.parametrize(("text", "match"), [
    ("ue_count: 5\narrival_rates: [1, 2, 3, 4, 5]\n", "ros__parameters"),   # flat, not ROS
    ("/**:\n  ue_count: 5\n", "ros__parameters"),                           # no ros__parameters
    ("- ue_count\n- 5\n", "ros__parameters"),                                # a list
    ("/**: {ros__parameters: [1, 2]}\n", "must be a mapping"),
    ("/**: {ros__parameters: {a: 1}\n", "not valid YAML"),
])
def test_files_not_in_the_ros_layout_are_refused(tmp_path: Path, text: str, match: str) -> None:
    # GIVEN a file that is not a ROS parameter file / WHEN it is read
    path = _write(tmp_path, text)
    # THEN the error names the file and what is wrong
    with pytest.raises(ConfigError, match=match) as err:
        load_parameter_file(path)
    assert str(path) in str(err.value)


def test_a_file_without_a_shared_section_is_refused(tmp_path: Path) -> None:
    # GIVEN a valid ROS parameter file with only a node's section
    path = _write(tmp_path, "uav_node:\n  ros__parameters:\n    policy: expert\n")
    # WHEN a scenario is read from it / THEN the error asks for a '/**:' section
    assert load_parameter_file(path) == {"uav_node": {"policy": "expert"}}
    with pytest.raises(ConfigError, match=r"no '/\*\*:' section"):
        scenario_from_file(path)


def test_invalid_values_in_a_file_name_the_parameter(tmp_path: Path) -> None:
    # GIVEN a file with a zero queue limit, and one with a wrongly typed value
    bad = _write(tmp_path, "/**:\n  ros__parameters:\n    queue_limit: 0\n", "bad.yaml")
    typed = _write(tmp_path, "/**:\n  ros__parameters:\n    queue_limit: lots\n", "typed.yaml")
    # THEN each error names the parameter and the value
    with pytest.raises(ConfigError, match=r"'queue_limit' = 0"):
        scenario_from_file(bad)
    with pytest.raises(ConfigError, match=r"'queue_limit' = 'lots' has the wrong type"):
        scenario_from_file(typed)
