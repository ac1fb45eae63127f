"""The PPO baseline (unvail_policy.rl, `unvail train-rl`): it learns on a tiny budget, its
checkpoint is the PPO actor's greedy choice, and it acts the same in the direct engine and the
ROS graph; `policy: rl` refuses a checkpoint that PPO did not write."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from unvail_model import PAPER
from unvail_policy import PolicyError, make_policy
from unvail_policy.rl import SB3_FILE, RlConfig, make_env, train_ppo

SMALL = PAPER.replace(events_per_frame=200, frames=2)
TINY = RlConfig(loads=(1.0,), episode_frames=1, steps=16_384, n_envs=4, n_steps=128,
                batch_size=128, reward="weighted", seed=1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[int, float]]]:
    out = tmp_path_factory.mktemp("rl")
    before = set(Path(tempfile.gettempdir()).glob("SB3-*"))
    result = train_ppo(SMALL, TINY, out)
    # stable-baselines3's default logger would leave an empty SB3-<date> folder per training
    assert set(Path(tempfile.gettempdir()).glob("SB3-*")) == before
    return out, result.curve


def test_training_improves_its_reward_on_a_tiny_budget(
        trained: tuple[Path, list[tuple[int, float]]]) -> None:
    out, curve = trained
    # the weighted reward at load 1.0: a policy that switches UE at random pays a switch at
    # most events (0.5 each); the mean reward per step of the first rollouts against the
    # last ones (measured: about 0.3 against 0.6)
    assert [s for s, _ in curve] == [512 * (i + 1) for i in range(len(curve))]
    first = np.mean([r for _, r in curve[:4]])
    last = np.mean([r for _, r in curve[-4:]])
    assert last > first + 0.15, curve
    for name in ("weights.npz", "config.json", "curve.csv", "rl.json", SB3_FILE):
        assert (out / name).is_file(), name


def test_the_checkpoint_is_the_actors_greedy_choice(
        trained: tuple[Path, list[tuple[int, float]]]) -> None:
    from stable_baselines3 import PPO

    out, _ = trained
    ppo = PPO.load(out / SB3_FILE, device="cpu")
    policy = make_policy("rl", model_path=out)
    env = make_env(SMALL, TINY)
    obs, _ = env.reset(seed=4)
    relay = env.unwrapped
    policy.reset(relay.scenario, relay._stepper.sectors)
    done, steps = False, 0
    while not done:   # one episode: a frame of 200 events
        action, _ = ppo.predict(obs, deterministic=True)
        k, _move = policy.decide(relay._stepper.observation)
        assert k == int(action)
        obs, _, terminated, truncated, _ = env.step(k)
        done, steps = terminated or truncated, steps + 1
    assert steps == SMALL.events_per_frame


def test_it_acts_the_same_in_the_direct_engine_and_the_graph(
        trained: tuple[Path, list[tuple[int, float]]], ros_domain_id: int) -> None:
    from unvail.runs.runner import run_scenario

    out, _ = trained
    cfg = SMALL.replace(runs=1)
    direct = run_scenario(cfg, engine="direct", policy=make_policy("rl", model_path=out),
                          trace=True)
    graph = run_scenario(cfg, engine="graph", policy=make_policy("rl", model_path=out),
                         trace=True, isolated=True)
    assert direct.trace and graph.trace == direct.trace
    assert graph.frames == direct.frames


def test_the_uav_node_runs_it_from_its_parameters(
        trained: tuple[Path, list[tuple[int, float]]], ros_domain_id: int) -> None:
    # `ros2 run unvail_uav uav_node ... -p policy:=rl -p model_path:=DIR`, in process
    import rclpy
    from rclpy.context import Context

    from unvail.runs.runner import _parameters
    from unvail_policy.rl_policy import RlPolicy
    from unvail_uav.uav_node import UavNode

    out, _ = trained
    context = Context()
    rclpy.init(context=context)
    try:
        node = UavNode(context=context, parameter_overrides=_parameters(
            SMALL, policy="rl", model_path=str(out)))
        assert isinstance(node.policy, RlPolicy) and node.policy.name == "rl"
        assert node.policy.provenance["trainer"] == "ppo"
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_rl_refuses_a_checkpoint_ppo_did_not_write_or_damaged(
        trained: tuple[Path, list[tuple[int, float]]], tmp_path: Path) -> None:
    import json
    import shutil

    out, _ = trained
    bc = tmp_path / "bc"
    shutil.copytree(out, bc)
    config = json.loads((bc / "config.json").read_text())
    config["format"] = "unvail-bc-checkpoint"
    (bc / "config.json").write_text(json.dumps(config))
    with pytest.raises(PolicyError, match="not a checkpoint of 'unvail train-rl'"):
        make_policy("rl", model_path=bc)
    # weights that are not the ones config.json names
    shutil.copytree(out, tmp_path / "torn")
    with open(tmp_path / "torn" / "weights.npz", "ab") as f:
        f.write(b"x")
    with pytest.raises(PolicyError, match="SHA-256"):
        make_policy("rl", model_path=tmp_path / "torn")
    with pytest.raises(PolicyError, match="needs model_path"):
        make_policy("rl")


def test_train_rl_command_writes_a_checkpoint_the_sweep_runs(tmp_path: Path) -> None:
    out = tmp_path / "rl"
    done = subprocess.run([sys.executable, "-m", "unvail.cli", "train-rl", "--out", str(out),
                           "--steps", "4096", "--loads", "0.5", "--episode-frames", "1",
                           "--quiet"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "stopped by steps" in done.stdout and (out / "config.json").is_file()
    # a second run into the same folder is refused without --force
    again = subprocess.run([sys.executable, "-m", "unvail.cli", "train-rl", "--out", str(out),
                            "--steps", "2048", "--quiet"], capture_output=True, text=True,
                           timeout=600)
    assert again.returncode != 0 and "--force" in again.stderr
    from unvail.sweeps.sweep_cells import parse_policies

    spec = parse_policies(f"expert,rl:{out}")[1]
    assert spec.name == "rl" and spec.make().name == "rl"
