from functools import partial

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

import racing
from racing.envs.track_env import TrackEnvConfig
from racing.envs.vector import GroupedVecEnv
from racing.errors import RacingError

SOURCES = ["procedural:circuit:3", "procedural:tightening:3", "meadow"]


def short_env(track: str):
    # short episodes, so that resets at episode ends (and their terminal observations) are met
    return Monitor(racing.make_env(track=track, observation="sonar", config=TrackEnvConfig(), max_episode_steps=40))


def env_fns(n: int):
    return [partial(short_env, SOURCES[k % len(SOURCES)]) for k in range(n)]


def roll(vec_env, steps: int = 100):
    vec_env.seed(7)
    record = [vec_env.reset().tolist(), [i.get("start_index") for i in vec_env.reset_infos]]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        observations, rewards, dones, infos = vec_env.step(rng.uniform(-1, 1, (vec_env.num_envs, 2)).astype(np.float32))
        record.append((observations.tolist(), rewards.tolist(), dones.tolist(),
                       [{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in info.items()
                         if k != "episode"} for info in infos]))
    vec_env.close()
    return record


@pytest.mark.parametrize("n_processes", [2, 3])
def test_grouped_envs_step_as_one_dummy_vec_env_does_bit_for_bit(n_processes):
    grouped = GroupedVecEnv(env_fns(5), n_processes=n_processes)
    assert grouped.num_envs == 5
    expected = roll(DummyVecEnv(env_fns(5)))
    got = roll(grouped)
    assert any(any(step[2]) for step in expected[2:])  # episodes ended on the way
    assert got == expected


def test_a_group_wrapper_wraps_each_group_where_it_steps_as_it_would_wrap_them_all():
    # frame stacking is per env, so stacking each group's envs gives what stacking all of them gives
    expected = roll(VecFrameStack(DummyVecEnv(env_fns(5)), n_stack=2))
    got = roll(GroupedVecEnv(env_fns(5), n_processes=2, wrap_group=partial(VecFrameStack, n_stack=2)))
    assert np.shape(got[0]) == (5, 2 * 21)  # stacked, in this process's group and the worker's
    assert got == expected


def test_attributes_and_methods_reach_the_env_they_name():
    vec_env = GroupedVecEnv(env_fns(4), n_processes=2)
    try:
        assert vec_env.get_attr("spec", [1, 3])[0].max_episode_steps == 40
        tracks = vec_env.env_method("get_wrapper_attr", "config")
        assert len(tracks) == 4 and all(isinstance(c, TrackEnvConfig) for c in tracks)
        assert vec_env.env_is_wrapped(Monitor) == [True] * 4
        vec_env.set_attr("marker", "set", indices=[2])
        assert vec_env.get_attr("marker", [2]) == ["set"]
    finally:
        vec_env.close()


def test_only_box_spaces_and_a_sensible_process_count_are_taken():
    with pytest.raises(ValueError, match="between 1 and the 2 envs"):
        GroupedVecEnv(env_fns(2), n_processes=3)
    with pytest.raises(ValueError, match="Box spaces only"):
        GroupedVecEnv([lambda: gym.make("FrozenLake-v1")] * 2, n_processes=2)


def test_an_env_a_worker_cannot_build_gives_its_one_line_here():
    with pytest.raises(RacingError, match="^no-such-track: "):
        GroupedVecEnv(env_fns(1) + [partial(short_env, "no-such-track")], n_processes=2)
