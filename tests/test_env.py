"""The Gymnasium environment (unvail_policy.env): Gymnasium's checker, the direct engine's run
event for event under the expert's actions, seeding, rewards, episodes, vector envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from unvail_model import PAPER, ExpertPolicy
from unvail_model.engine import run_direct
from unvail_model.metrics import EventRecord
from unvail_policy.env import ENV_ID, REWARDS, RelayEnv

SMALL = PAPER.replace(events_per_frame=200, frames=3)


def _episode(env: RelayEnv, seed: int | None = None, policy: str = "expert",
             options: dict[str, int] | None = None
             ) -> tuple[list[int], list[float], list[dict[str, object]], bool, bool]:
    obs, info = env.reset(seed=seed, options=options)
    actions: list[int] = []
    rewards: list[float] = []
    infos = [info]
    rng = np.random.default_rng(0)
    while True:
        k = env.expert_action() if policy == "expert" else int(rng.integers(env._n))
        obs, reward, terminated, truncated, info = env.step(k)
        assert env.observation_space.contains(obs)
        actions.append(k)
        rewards.append(float(reward))
        infos.append(info)
        if terminated or truncated:
            return actions, rewards, infos, terminated, truncated


def test_gymnasiums_checker_passes() -> None:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")   # the checker warns of what it finds: none allowed
        check_env(RelayEnv(SMALL, frames=1), skip_render_check=True)
    env = gym.make(ENV_ID, scenario=SMALL, frames=1)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs) and env.action_space.n == SMALL.ue_count


def test_expert_actions_give_the_direct_engines_run_event_for_event() -> None:
    # GIVEN the direct engine's trace of run 1 of seed 7 under the expert
    cfg = SMALL.replace(seed=7)
    trace: list[EventRecord] = []
    direct = run_direct(cfg, ExpertPolicy(), 1, cfg.frames, sink=lambda r, d: trace.append(r))
    # WHEN the environment plays that run with the expert's actions, observing each event
    env = RelayEnv(cfg)
    obs, _ = env.reset(seed=7, options={"run": 1})
    frames = []
    for rec in trace:
        # THEN what it observes at each event is what the engine's UAV observed
        assert tuple(int(q) for q in obs["queue_lengths"]) == rec.queue_lengths
        assert int(obs["active_ue"]) == (rec.active_ue if rec.active_ue >= 0 else cfg.ue_count)
        assert int(obs["uav_sector"]) == rec.uav_sector_before
        assert env.expert_action() == rec.ue
        obs, _, terminated, truncated, info = env.step(rec.ue)
        assert info["time"] == rec.time + (rec.service_time if rec.delivered
                                           else cfg.decision_delay)
        if "frame_metrics" in info:
            frames.append(info["frame_metrics"])
    assert truncated and not terminated
    # AND its frames are the engine's, row for row
    assert frames == direct.frames


def test_reset_seeds_runs_and_episodes() -> None:
    env = RelayEnv(SMALL, frames=1)
    a = _episode(env, seed=5)
    # the same seed again: the same episode
    assert _episode(env, seed=5)[:2] == a[:2]
    # reset() without a seed: the next run of that seed, another episode
    b = _episode(env)
    assert b[2][0]["run"] == 1 and b[:2] != a[:2]
    assert _episode(env, seed=5, options={"run": 1})[:2] == b[:2]
    # one-frame episodes: truncated after events_per_frame steps
    assert len(a[0]) == SMALL.events_per_frame and a[4] and not a[3]


def test_an_empty_battery_terminates_the_episode() -> None:
    env = RelayEnv(SMALL.replace(battery_min=2.0, battery_max=2.0))
    actions, _, infos, terminated, truncated = _episode(env, seed=1, policy="random")
    assert terminated and not truncated and len(actions) < SMALL.frames * 200
    assert infos[-1]["frame_metrics"].battery == 0.0


@pytest.mark.parametrize("reward", REWARDS)
def test_rewards_add_up_to_the_frames_metrics(reward: str) -> None:
    env = RelayEnv(SMALL, reward=reward)
    _, rewards, infos, _, _ = _episode(env, seed=2, policy="random")
    frames = [i["frame_metrics"] for i in infos if "frame_metrics" in i]
    total = sum(rewards)
    delivered = sum(f.delivered for f in frames)
    energy = sum(f.energy for f in frames)
    service = sum(f.service_time for f in frames)
    # the drops after the first event's arrivals (a random policy drops packets here)
    drops = sum(f.dropped for f in frames) - int(infos[0]["dropped"])  # type: ignore[call-overload]
    assert drops > 0
    expected = {"delivered": delivered, "drops": -drops, "energy": -energy,
                "edt": sum(f.edt for f in frames),
                "weighted": delivered - drops - 0.5 * energy - service}[reward]
    assert total == pytest.approx(expected, rel=1e-9)


def test_bad_arguments_say_what_is_allowed() -> None:
    with pytest.raises(ValueError, match="reward 'edts' is not one of weighted"):
        RelayEnv(SMALL, reward="edts")
    env = RelayEnv(SMALL)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"allowed 0\.\.4"):
        env.step(5)


@pytest.mark.parametrize("kind", ["sync", "async"])
def test_vector_envs_step_every_copy(kind: str) -> None:
    make = gym.vector.SyncVectorEnv if kind == "sync" else gym.vector.AsyncVectorEnv
    envs = make([lambda: RelayEnv(SMALL, frames=1) for _ in range(2)])
    try:
        obs, _ = envs.reset(seed=[1, 2])
        assert obs["queue_lengths"].shape == (2, SMALL.ue_count)
        for _ in range(SMALL.events_per_frame):
            obs, _, terminated, truncated, _ = envs.step(np.array([0, 1]))
        assert truncated.all() and not terminated.any()   # both one-frame episodes ended
    finally:
        envs.close()


def test_the_command_line_starts_without_the_rl_packages() -> None:
    # gymnasium and stable-baselines3 hidden: every command but train-rl's run still parses
    import subprocess
    import sys

    code = ("import sys\n"
            "class Block:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] in ('gymnasium', 'stable_baselines3'):\n"
            "            raise ImportError(name)\n"
            "sys.meta_path.insert(0, Block())\n"
            "from unvail.cli import build_parser\n"
            "build_parser().parse_args(['launch', '--frames', '1', '--out', 'x'])\n"
            "build_parser().parse_args(['train-rl', '--out', 'x'])\n"
            "print('ok')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr
