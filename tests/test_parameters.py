"""Bad parameters are refused, not guessed: an unknown name (with the nearest valid one), a
wrong type or a list of the wrong length in a parameter file or a ``-p`` override is an error
for ``unvail emulate`` (both engines), the parameter-file check ``unvail launch`` calls, and
every node executable; sections and parameters of other tools stay accepted."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

from unvail.cli import main
from unvail_model import ConfigError
from unvail_model.config import (
    NODE_PARAMETERS,
    SCENARIO_PARAMETERS,
    check_parameter_file,
    parse_parameter_arguments,
    scenario_from_file,
)

REPO = Path(__file__).resolve().parents[1]
PAPER_YAML = (REPO / "config" / "paper.yaml").read_text()


def _variant(tmp_path: Path, old: str, new: str, name: str = "x.yaml",
             extra: str = "") -> Path:
    assert old in PAPER_YAML
    path = tmp_path / name
    path.write_text(PAPER_YAML.replace(old, new, 1) + extra)
    return path


# -- the parameter file check (emulate, launch, every command that reads a scenario) ---------
def test_typo_in_the_shared_section_names_the_nearest_parameter(tmp_path: Path) -> None:
    # GIVEN the paper file with 'arrival_rates' misspelt
    path = _variant(tmp_path, "    arrival_rates:", "    arival_rates:")
    # WHEN it is checked or read / THEN the error names the file, section, name and fix
    want = (f"unknown parameter 'arival_rates' in {path} (section /**); "
            "did you mean 'arrival_rates'?")
    with pytest.raises(ConfigError) as err:
        check_parameter_file(path)
    assert str(err.value) == want
    with pytest.raises(ConfigError, match="did you mean 'arrival_rates'"):
        scenario_from_file(path)


def test_typo_in_a_node_section_is_checked_against_that_node(tmp_path: Path) -> None:
    # GIVEN a UAV section with a misspelt policy, and a UE section with a BS parameter
    uav = _variant(tmp_path, "    policy: expert", "    polcy: expert")
    ue = _variant(tmp_path, "uav:\n", "ue_3:\n  ros__parameters:\n    output_dir: out\nuav:\n",
                  name="ue.yaml")
    # THEN each is refused with the section named
    with pytest.raises(ConfigError, match=r"'polcy' in .*\(section uav\); did you mean 'policy'"):
        check_parameter_file(uav)
    with pytest.raises(ConfigError, match=r"'output_dir' in .*\(section ue_3\)"):
        check_parameter_file(ue)


def test_other_tools_and_ros_standard_parameters_are_accepted(tmp_path: Path) -> None:
    # GIVEN sections of other tools' nodes, rclpy's own parameters and QoS overrides, and
    # node parameters in the shared section (every node reads /**)
    extra = ("foxglove_bridge:\n  ros__parameters:\n    port: 8765\n    anything_else: 1\n"
             "/rviz:\n  ros__parameters:\n    use_sim_time: true\n"
             "ue_*:\n  ros__parameters:\n    arrival_rate: 4.0\n"
             "bs:\n  ros__parameters:\n    output_dir: out\n    start_type_description_service:"
             " false\n    qos_overrides./clock.publisher.depth: 5\n")
    path = _variant(tmp_path, "    seed: 0\n", "    seed: 0\n    telemetry_period: 5\n",
                    extra=extra)
    # THEN the file passes and the scenario is the paper's
    sections = check_parameter_file(path, node="ue_2")
    assert sections["foxglove_bridge"]["port"] == 8765
    assert scenario_from_file(path).arrival_rates == (3.0, 5.0, 10.0, 8.0, 7.0)


@pytest.mark.parametrize(("old", "new", "match"), [
    ("service_rate: 6.0", "service_rate: fast", r"'service_rate' = 'fast' has the wrong type: "
                                                r"expected a number"),
    ("service_rate: 6.0", "service_rate: '6.0'", r"'service_rate' = '6.0' has the wrong type"),
    ("queue_limit: 200", "queue_limit: true", r"'queue_limit' = True has the wrong type: "
                                              r"expected an integer"),
    ("arrival_rates: [3.0, 5.0, 10.0, 8.0, 7.0]", "arrival_rates: [3.0, x, 10.0, 8.0, 7.0]",
     r"'arrival_rates\[1\]' = 'x' has the wrong type"),
    ("arrival_rates: [3.0, 5.0, 10.0, 8.0, 7.0]", "arrival_rates: [1.0, 2.0]",
     r"'arrival_rates' = \[1.0, 2.0\] is invalid: needs exactly ue_count = 5 values"),
    ("placement: fixed", "placement: 3", r"'placement' = 3 has the wrong type: expected a str"),
    ("    policy: expert", "    policy: 3", r"'policy' = 3 has the wrong type.*section uav"),
])
def test_wrong_types_and_lengths_are_refused(tmp_path: Path, old: str, new: str,
                                             match: str) -> None:
    path = _variant(tmp_path, old, new)
    with pytest.raises(ConfigError, match=match) as err:
        check_parameter_file(path)
    assert str(path) in str(err.value)


def test_parameter_arguments_are_checked() -> None:
    # GIVEN -p arguments as ROS writes them / THEN known ones parse with their YAML types
    assert parse_parameter_arguments(["seed:=4", "arrival_rates:=[1, 2.5]"]) == {
        "seed": 4, "arrival_rates": (1.0, 2.5)}
    # AND a typo, a wrong type, a node's parameter or a malformed argument is refused
    for arg, match in [("arival_rates:=[1,2]", "did you mean 'arrival_rates'"),
                       ("service_rate:=fast", "'service_rate' = 'fast' has the wrong type"),
                       ("telemetry_period:=3", "a node's parameter"),
                       ("seed", "expected NAME:=VALUE")]:
        with pytest.raises(ConfigError, match=match):
            parse_parameter_arguments([arg])


# -- unvail emulate -------------------------------------------------------------------------------
@pytest.mark.parametrize("engine", ["direct", pytest.param("graph", marks=pytest.mark.ros)])
def test_emulate_refuses_a_typo_in_the_file_and_in_p(
        tmp_path: Path, engine: str, capfd: pytest.CaptureFixture[str],
        ros_domain_id: int) -> None:
    typo = _variant(tmp_path, "    arrival_rates:", "    arival_rates:")
    base = ["emulate", "--engine", engine, "--runs", "1", "--frames", "1", "--quiet",
            "--out", str(tmp_path / "out")]
    # WHEN the file has a typo / THEN exit code 2, the message names it and nothing is written
    assert main([*base, "--config", str(typo)]) == 2
    err = capfd.readouterr().err
    assert "unknown parameter 'arival_rates'" in err and "did you mean 'arrival_rates'" in err
    assert str(typo) in err
    # AND the same for -p
    assert main([*base, "-p", "arival_rates:=[1.0,2.0,3.0,4.0,5.0]"]) == 2
    err = capfd.readouterr().err
    assert "unknown parameter 'arival_rates' in -p" in err and "'arrival_rates'?" in err
    # AND for a list of the wrong length and a wrong type given with -p
    assert main([*base, "-p", "arrival_rates:=[1.0,2.0]"]) == 2
    assert "needs exactly ue_count = 5 values" in capfd.readouterr().err
    assert main([*base, "-p", "service_rate:=fast"]) == 2
    assert "'service_rate' = 'fast' has the wrong type" in capfd.readouterr().err
    assert not (tmp_path / "out").exists()
    # AND a valid -p changes the scenario
    assert main([*base, "-p", "seed:=7"]) == 0
    assert '"seed": 7' in (tmp_path / "out" / "summary.json").read_text()


# -- the nodes --------------------------------------------------------------------------------

@pytest.mark.ros
def test_node_parameter_table_is_what_the_nodes_declare(context: object, tmp_path: Path) -> None:
    # GIVEN every node of the graph / THEN its own parameters are the table's, exactly
    from unvail.bags.recorder_node import BagRecorderNode
    from unvail_bs.bs_node import BsNode
    from unvail_model import ExpertPolicy
    from unvail_uav.uav_node import UavNode
    from unvail_ue.ue_node import UeNode

    standard = {"use_sim_time", "start_type_description_service"}
    nodes = {"bs": BsNode(context=context), "uav": UavNode(context=context,
                                                           policy=ExpertPolicy()),
             "ue": UeNode(context=context),
             "recorder": BagRecorderNode(tmp_path / "bag", context=context)}
    try:
        for kind, node in nodes.items():
            declared = set(node.get_parameters_by_prefix("")) - standard - SCENARIO_PARAMETERS
            assert declared == set(NODE_PARAMETERS[kind]), (
                f"{kind}: add {sorted(declared - set(NODE_PARAMETERS[kind]))} to / remove "
                f"{sorted(set(NODE_PARAMETERS[kind]) - declared)} from "
                "unvail_model.config.NODE_PARAMETERS")
    finally:
        for node in nodes.values():
            node.destroy_node()


@pytest.mark.ros
def test_node_check_refuses_unknown_overrides(context: object) -> None:
    # GIVEN a UE node built with a misspelt override (rclpy ignores it)
    from rclpy.parameter import Parameter

    from unvail_ros import compat
    from unvail_ros.params import check_node_overrides
    from unvail_ue.ue_node import UeNode

    for fallback in (False, True):
        with compat.forced_fallback() if fallback else _nothing():
            node = UeNode(node_name="ue_1", context=context, parameter_overrides=[
                Parameter("ue_id", value=1), Parameter("telemetry_period", value=3)])
            check_node_overrides(node)   # another node's parameter: accepted
            node.destroy_node()
    node = UeNode(node_name="ue_1", context=context,
                  parameter_overrides=[Parameter("ue_idd", value=1)])
    # WHEN checked / THEN the error names the node, the parameter and the nearest name
    with pytest.raises(ConfigError, match=r"unknown parameter 'ue_idd' in the overrides of node "
                                          r"/ue_1 .*did you mean 'ue_id'\?"):
        check_node_overrides(node)
    node.destroy_node()
    # AND a wrong type of a node parameter is refused when it is declared
    with pytest.raises(ConfigError, match=r"'arrival_rate' = 'fast' has the wrong type"):
        UeNode(context=context, parameter_overrides=[Parameter("arrival_rate", value="fast")])


@pytest.mark.ros
@pytest.mark.parametrize(("extra", "refused"), [
    # -p after the file, of the file's types (or a number for a number): all taken
    (["-p", "seed:=7", "-p", "arrival_rates:=[1.0,2.0,3.0,4.0,50.0]", "-p", "placement:=fixed",
      "-p", "start_time:=5", "-p", "name:=x", "-p", "use_sim_time:=false",
      "-p", "battery_max:=5e4", "-p", "ue_id:=2"], None),
    # a -p of another type than the file's value: rcl keeps the file's, silently
    (["-p", "service_rate:=fast"], "-p service_rate:=fast did not take effect"),
    (["-p", "arrival_rates:=[1.0,2.0]", "-p", "seed:=1"], None),   # (the list check is later)
])
def test_node_check_refuses_p_overrides_that_did_not_take_effect(
        ros_domain_id: int, extra: list[str], refused: str | None) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from unvail_ros.params import check_node_overrides

    args = ["ue_node", "--ros-args", "--params-file", str(REPO / "config/paper.yaml"), *extra]
    ctx = Context()
    rclpy.init(context=ctx, args=args)
    try:
        node = Node("ue_node", context=ctx)
        if refused is None:
            check_node_overrides(node, args)
        else:
            with pytest.raises(ConfigError, match=refused):
                check_node_overrides(node, args)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
def test_a_node_section_keeps_its_value_over_p_for_every_node_but_not_over_p_for_the_node(
        ros_domain_id: int) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from unvail_ros.params import check_node_overrides

    def check(extra: list[str]) -> str:
        """The UAV node's policy with config/paper.yaml (its `uav:` section says expert)."""
        args = ["uav_node", "--ros-args", "--params-file", str(REPO / "config/paper.yaml"),
                *extra]
        ctx = Context()
        rclpy.init(context=ctx, args=args)
        try:
            node = Node("uav", context=ctx, automatically_declare_parameters_from_overrides=True)
            try:
                check_node_overrides(node, args)
                return str(node.get_parameter("policy").value)
            finally:
                node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)

    # a -p for every node loses to the file's section: refused, naming the form that works
    with pytest.raises(ConfigError, match=r"-p policy:=human did not take effect on node /uav"
                                          r".*give -p uav:policy:=VALUE"):
        check(["-p", "policy:=human"])
    # the node's own -p wins; another node's is not this node's
    assert check(["-p", "uav:policy:=human"]) == "human"
    assert check(["-p", "bs:policy:=human"]) == "expert"


class _nothing:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def _exe(install: Path, pkg: str, name: str) -> str:
    path = install / pkg / "lib" / pkg / name
    assert os.access(path, os.X_OK), f"{path} missing or not executable"
    return str(path)


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("fallback", ["0", "1"], ids=["hook", "fallback"])
def test_node_processes_refuse_typos_at_start(
        colcon_install: Path, colcon_env: Callable[..., dict[str, str]], tmp_path: Path,
        fallback: str) -> None:
    typo = _variant(tmp_path, "    arrival_rates:", "    arival_rates:")
    uav_typo = _variant(tmp_path, "    policy: expert", "    polcy: expert", name="uav.yaml")
    env = colcon_env(UNVAIL_COMPAT_FALLBACK=fallback)
    paper = str(REPO / "config" / "paper.yaml")
    cases = [
        # (executable, ros arguments, expected message)
        (("unvail_ue", "ue_node"), ["--params-file", str(typo), "-p", "ue_id:=1", "-r",
                                    "__node:=ue_1"],
         "unknown parameter 'arival_rates' in the overrides of node /ue_1"),
        (("unvail_ue", "ue_node"), ["--params-file", paper, "-p", "ue_idd:=1"],
         "unknown parameter 'ue_idd' in the overrides of node /ue_node"),
        (("unvail_uav", "uav_node"), ["--params-file", str(uav_typo), "-r", "__node:=uav"],
         "unknown parameter 'polcy' in the overrides of node /uav"),
        (("unvail_bs", "bs_node"), ["--params-file", paper, "-p", "output_dri:=x"],
         "did you mean 'output_dir'?"),
        # rcl keeps the file's value over a -p of another type, silently: refused here
        (("unvail_ue", "ue_node"), ["--params-file", paper, "-p", "service_rate:=fast"],
         "-p service_rate:=fast did not take effect on node /ue_node"),
        (("unvail", "recorder_node"), ["-p", "service_rate:=fast",
                                       "-p", f"bag_path:={tmp_path / 'bag'}"],
         "'service_rate' = 'fast' has the wrong type"),
    ]
    for (pkg, exe), args, message in cases:
        proc = subprocess.run([_exe(colcon_install, pkg, exe), "--ros-args", *args], env=env,
                              capture_output=True, text=True, timeout=60, check=False)
        # THEN each exits at once with code 2 and one line that names the parameter
        assert proc.returncode == 2, (exe, proc.returncode, proc.stderr[-2000:])
        assert message in proc.stderr, (exe, proc.stderr[-2000:])
        if message.startswith("unknown parameter"):
            assert "did you mean" in proc.stderr
    assert not (tmp_path / "bag").exists()
