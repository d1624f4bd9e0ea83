import pickle
from dataclasses import replace
from functools import partial
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import racing
from racing.envs.scripted import CentreLineDriver, centre_line_action
from racing.configuration import ConfigError
from racing.envs.starts import StartConfig
from racing.envs.track_env import TrackEnv, TrackEnvConfig
from racing.evaluation.rollout import EpisodeCap, make_eval_env
from racing.envs.wrappers import FrameStack
from racing.tracks.errors import TrackError


@pytest.mark.slow
@pytest.mark.parametrize("observation", ["sonar", "camera", "both"])
def test_env_checkers_pass_without_warnings(observation):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("racing/Track-v0", track="meadow", observation=observation, render_mode="rgb_array")
        gym_check_env(env.unwrapped)
        sb3_check_env(env.unwrapped, warn=True)
        env.close()


def rollout(env, seed, steps=200):
    obs, info = env.reset(seed=seed)
    trace = [np.asarray(obs, dtype=np.float64).copy()]
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        action = centre_line_action(info) + rng.normal(0, 0.2, 2).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(np.clip(action, -1, 1))
        trace.append(np.concatenate([np.asarray(obs, dtype=np.float64), [reward, info["distance_m"]]]))
        if terminated or truncated:
            obs, info = env.reset()
    return trace


def test_same_seed_same_trajectory_and_different_seeds_diverge():
    config = dict(track="harbour", sensor_noise_std=0.01)
    a = rollout(gym.make("racing/Track-v0", **config), seed=3)
    b = rollout(gym.make("racing/Track-v0", **config), seed=3)
    c = rollout(gym.make("racing/Track-v0", **config), seed=4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_scripted_driver_completes_a_lap_and_distance_is_centre_line_progress():
    env = gym.make("racing/Track-v0", track="switchback", max_laps=1)
    obs, info = env.reset(seed=0, options={"start_s_m": 0.0, "start_lateral_m": 0.0, "start_yaw_offset_rad": 0.0})
    total_reward = 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(centre_line_action(info, 14.0))
        total_reward += reward
        if terminated or truncated:
            break
    track_length = env.unwrapped.track.length_m
    assert info["truncation"] == "lap_limit" and info["laps"] == 1
    assert info["distance_m"] == pytest.approx(track_length, abs=5.0)
    assert total_reward == pytest.approx(info["distance_m"], abs=1e-6)
    assert obs.shape == (21,)


def hold_until_terminated(env, action, steps=400) -> dict:
    """Hold one action until the episode terminates (or ``steps`` run out); the last info."""
    info = {}
    for _ in range(steps):
        _, _, terminated, _, info = env.step(np.array(action, dtype=np.float32))
        if terminated:
            break
    return info


def test_reversing_over_the_start_line_counts_nothing():
    env = TrackEnv(track="meadow", config=None)
    env.reset(seed=0, options={"start_s_m": 5.0, "start_lateral_m": 0.0, "start_yaw_offset_rad": np.pi})
    info = hold_until_terminated(env, [0.0, 0.6], steps=200)
    assert info["termination"] == "backwards"
    assert info["laps"] == 0 and info["distance_m"] < 0
    assert info["reward_penalty"] == -env.config.termination_penalty


def test_off_track_and_stuck_are_detected():
    env = TrackEnv(track="meadow")
    with pytest.raises(gym.error.ResetNeeded, match="never reset"):
        env.step([0.0, 0.0])
    env.reset(seed=0)
    assert hold_until_terminated(env, [1.0, 1.0])["termination"] == "off_track"
    with pytest.raises(gym.error.ResetNeeded, match=r"the episode ended \(off_track\)"):
        env.step([0.0, 0.0])
    env.reset(seed=0)
    info = hold_until_terminated(env, [0.0, -1.0])
    assert info["termination"] == "stuck" and info["sim_time_s"] == pytest.approx(5.05, abs=0.06)


def test_barrier_contact_when_off_track_does_not_terminate():
    env = TrackEnv(track="meadow", config=replace(TrackEnvConfig(), off_track_terminates=False))
    env.reset(seed=0)
    assert hold_until_terminated(env, [0.15, 1.0])["termination"] == "crashed"


@pytest.mark.slow
def test_frame_stack_and_segmentation():
    env = FrameStack(gym.make("racing/Track-v0", track="sweepfield", observation="camera"), n_frames=3)
    obs, info = env.reset(seed=1)
    assert obs.shape == (3, 64, 64) and obs.dtype == np.uint8
    assert np.array_equal(obs[0], obs[2])
    for _ in range(10):
        obs, _, _, _, info = env.step(np.array([0.0, 1.0], dtype=np.float32))
    assert not np.array_equal(obs[0], obs[2])  # the car moved between the oldest and newest frame
    assert info["segmentation"].shape == (64, 64)
    assert obs[-1].std() > 10
    both = FrameStack(gym.make("racing/Track-v0", track="sweepfield", observation="both"))
    obs, _ = both.reset(seed=1)
    assert obs["camera"].shape == (3, 64, 64) and obs["sonar"].shape == (21,)


def test_render_shows_a_picture():
    env = gym.make("racing/Track-v0", track="harbour", observation="both", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([0.0, 1.0], dtype=np.float32))
    image = env.render()
    assert image.shape == (320, 480, 3) and image.dtype == np.uint8
    assert image.reshape(-1, 3).std(axis=0).min() > 20


@pytest.mark.slow
def test_pickles_and_runs_under_subprocess_vec_env():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    env = TrackEnv(track="meadow", sensor_noise_std=0.02)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.config == env.config
    vec = SubprocVecEnv([partial(racing.make_env, track="meadow") for _ in range(2)], start_method="spawn")
    vec.seed(0)
    obs = vec.reset()
    obs, rewards, dones, infos = vec.step(np.zeros((2, 2), dtype=np.float32))
    assert obs.shape == (2, 21) and "distance_m" in infos[0]
    vec.close()


@pytest.mark.slow
def test_track_lists_and_procedural_tracks():
    env = TrackEnv(track=["meadow", "harbour", "procedural"])
    names = set()
    for seed in range(6):
        _, info = env.reset(seed=seed)
        names.add(info["track"])
    assert len(names) >= 2
    fixed = TrackEnv(track="procedural:5")
    _, info = fixed.reset(seed=0)
    assert info["track"] == "procedural-5"
    technical = TrackEnv(track="procedural:technical:5")
    _, info = technical.reset(seed=0)
    assert info["track"] == "procedural-technical-5"
    with pytest.raises(ValueError, match="must be an integer"):
        TrackEnv(track="procedural:technical:five")
    for env in (env, fixed, technical):
        env.close()


def test_bad_arguments_fail_clearly():
    with pytest.raises(TrackError, match="no such track"):
        TrackEnv(track="atlantis")
    with pytest.raises(ValueError, match="observation must be one of"):
        TrackEnv(observation="lidar")
    env = TrackEnv(track="meadow")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


def rss_mb():
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * 4096 / 2**20


@pytest.mark.slow
def test_create_step_close_cycles_do_not_leak():
    def cycle():
        env = gym.make("racing/Track-v0", track="switchback", observation="both")
        env.reset(seed=0)
        for _ in range(10):
            env.step(np.array([0.0, 1.0], dtype=np.float32))
        env.close()

    for _ in range(10):
        cycle()
    before = rss_mb()
    for _ in range(40):  # a world kept per cycle (bodies, meshes) would add megabytes each
        cycle()
    growth = (rss_mb() - before) / 40
    assert growth < 0.4, f"{growth:.3f} MB per cycle"


def test_start_anywhere_draws_the_start_along_the_lap_and_evaluation_starts_at_the_line():
    env = TrackEnv(track="meadow", config=TrackEnvConfig(start=StartConfig(anywhere=True)))
    starts = []
    for seed in range(8):
        env.reset(seed=seed)
        track = env.unwrapped.track
        state = env.unwrapped.car.state
        starts.append(float(np.argmin(np.hypot(*(track.xy_m - (state.x, state.y)).T))) / track.n_points * track.length_m)
        assert env.unwrapped.car.state.vx == 0.0
    env.reset(seed=3)
    first = (env.unwrapped.car.state.x, env.unwrapped.car.state.y)
    assert np.ptp(starts) > 0.5 * track.length_m  # spread over the lap, not within 10 m of the line
    env.reset(seed=3)
    assert (env.unwrapped.car.state.x, env.unwrapped.car.state.y) == first
    env.close()
    driver = CentreLineDriver(env_config=TrackEnvConfig(start=StartConfig(anywhere=True)))
    eval_env = make_eval_env(driver, "meadow", EpisodeCap(max_laps=1))
    assert eval_env.unwrapped.config.start == StartConfig()
    eval_env.close()


def test_a_drawn_start_speed_stays_below_the_grip_of_the_turn_ahead():
    config = TrackEnvConfig(start=StartConfig(anywhere=True, speed_max_mps=50.0))
    env = TrackEnv(track="switchback", config=config)
    speeds = []
    for seed in range(60):
        env.reset(seed=seed)
        track, state = env.unwrapped.track, env.unwrapped.car.state
        index = int(np.argmin(np.hypot(*(track.xy_m - (state.x, state.y)).T)))
        ahead = (index + np.arange(int(config.start.speed_lookahead_m / (track.length_m / track.n_points)))) % track.n_points
        grip_limit = np.sqrt(config.start.speed_grip_share * config.car.tyre_grip * 9.81
                             / np.abs(track.curvature[ahead]).max())
        assert 0.0 <= state.vx <= min(50.0, grip_limit) + 1e-6
        speeds.append(state.vx)
    assert max(speeds) > 30.0 and min(speeds) < 10.0  # drawn over the range, not pinned to one value
    env.reset(seed=0, options={"start_speed_mps": 12.0})
    assert env.unwrapped.car.state.vx == 12.0
    env.close()
    eval_env = make_eval_env(CentreLineDriver(env_config=config), "switchback", EpisodeCap(max_laps=1))
    eval_env.reset(seed=0)
    assert eval_env.unwrapped.car.state.vx == 0.0
    eval_env.close()


def braking_start_config(floor_share: float) -> TrackEnvConfig:
    """Every start in the braking zone of a tight turn, at up to 60 m/s."""
    return TrackEnvConfig(start=StartConfig(anywhere=True, speed_max_mps=60.0, braking_share=1.0,
                                            braking_speed_floor_share=floor_share))


@pytest.mark.slow
@pytest.mark.parametrize("floor_share", [0.0, 1.0])
def test_braking_zone_starts_can_all_be_saved_by_braking_hard(floor_share):
    config = braking_start_config(floor_share)
    env = TrackEnv(track="procedural:circuit:7", config=config)
    speeds = []
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        track, state = env.unwrapped.track, env.unwrapped.car.state
        tight = np.abs(track.curvature) > 1.0 / config.start.tight_turn_radius_m
        spacing_m = track.length_m / track.n_points
        index = int(np.argmin(np.hypot(*(track.xy_m - (state.x, state.y)).T)))
        ahead = tight[(index + np.arange(1, int(config.start.braking_zone_m / spacing_m) + 1)) % track.n_points]
        assert ahead.any() and not tight[index], seed  # in the braking zone of a tight turn
        speeds.append(state.vx)
        for _ in range(400):  # brake hard to a crawl along the centre line: it must make the turn
            obs, reward, terminated, truncated, info = env.step(centre_line_action(info, target_speed_mps=8.0))
            assert not terminated, (seed, info["termination"])
    assert max(speeds) > 40.0  # fast starts are drawn, not only slow ones
    env.close()
    with pytest.raises(ConfigError, match=r"braking_share: must be in \[0, 1\]"):
        StartConfig(braking_share=1.5)
    with pytest.raises(ConfigError, match=r"braking_speed_floor_share: must be in \[0, 1\]"):
        StartConfig(braking_speed_floor_share=-0.1)


def test_braking_speed_floor_draws_starts_near_the_fastest_that_can_be_saved():
    def starts(floor_share):
        env = TrackEnv(track="procedural:circuit:7", config=braking_start_config(floor_share))
        poses = []
        for seed in range(30):
            env.reset(seed=seed)
            state = env.unwrapped.car.state
            poses.append((state.x, state.y, state.vx))
        env.close()
        return np.array(poses)

    uniform, at_cap, near_cap = starts(0.0), starts(1.0), starts(0.8)
    assert np.array_equal(uniform[:, :2], at_cap[:, :2])  # the same places: only the speed draw differs
    assert np.all(at_cap[:, 2] >= uniform[:, 2] - 1e-9)  # the cap is the fastest any start gets
    assert np.all(near_cap[:, 2] >= 0.8 * at_cap[:, 2] - 1e-9) and np.all(near_cap[:, 2] <= at_cap[:, 2] + 1e-9)
    assert np.mean(at_cap[:, 2] - uniform[:, 2]) > 5.0
