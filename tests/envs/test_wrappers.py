import json
from pathlib import Path

import numpy as np
import pytest

from racing.envs.track_env import TrackEnv, TrackEnvConfig
from racing.envs.wrappers import MirroredEpisodes

SWITCHBACK = Path(__file__).resolve().parents[2] / "tracks" / "switchback.json"
SYMMETRIC_RAYS = (-90.0, -45.0, -20.0, -5.0, 0.0, 5.0, 20.0, 45.0, 90.0)


def mirror_image(track: dict) -> dict:
    """The track reflected in the x axis: its turns change hands, its left and right widths swap."""
    return {**track, "name": track["name"] + " mirrored",
            "centerline_m": [[x, -y] for x, y in track["centerline_m"]],
            "width_left_m": track["width_right_m"], "width_right_m": track["width_left_m"]}


@pytest.mark.parametrize("include_pose", [False, True])
def test_a_mirrored_episode_is_the_mirror_image_track(write_track, include_pose):
    """Driven with the same actions, the mirror-image track shown mirrored observes what the
    track itself does: the wrapper's reversal of rays and signs is the reflection of the world."""
    config = TrackEnvConfig(ray_angles=SYMMETRIC_RAYS, include_pose=include_pose,
                            start_jitter_lateral_m=0.0, start_jitter_yaw_deg=0.0)
    track = json.loads(SWITCHBACK.read_text())
    original = TrackEnv(SWITCHBACK, observation="sonar", config=config)
    mirrored = MirroredEpisodes(TrackEnv(write_track(mirror_image(track)), observation="sonar", config=config), share=1.0)
    obs_a, _ = original.reset(seed=3)
    obs_b, info_b = mirrored.reset(seed=3)
    assert info_b["mirrored"]
    np.testing.assert_allclose(obs_b, obs_a, atol=1e-4)
    for k in range(80):
        action = np.array([0.6 * np.sin(k / 7.0), 0.5], dtype=np.float32)
        obs_a, reward_a, *_ , info_a = original.step(action)
        obs_b, reward_b, *_ , info_b = mirrored.step(action)
        np.testing.assert_allclose(obs_b, obs_a, atol=2e-3)
        assert reward_b == pytest.approx(reward_a, abs=1e-3)
    assert info_b["distance_m"] == pytest.approx(info_a["distance_m"], abs=0.05)
    assert abs(info_a["lateral_m"]) > 0.5  # the steering moved the car off the centre line


def test_mirror_share_is_drawn_per_episode_and_seeded():
    config = TrackEnvConfig(ray_angles=SYMMETRIC_RAYS)

    def draws(seed: int) -> list[bool]:
        env = MirroredEpisodes(TrackEnv(SWITCHBACK, observation="sonar", config=config), share=0.5)
        env.reset(seed=seed)
        return [env.reset()[1]["mirrored"] for _ in range(40)]

    first = draws(0)
    assert first == draws(0)
    assert 10 < sum(first) < 30
    unmirrored = MirroredEpisodes(TrackEnv(SWITCHBACK, observation="sonar", config=config), share=0.0)
    obs, info = unmirrored.reset(seed=0)
    assert not info["mirrored"]


def test_mirroring_refuses_asymmetric_rays_and_bad_shares():
    with pytest.raises(ValueError, match="symmetric"):
        MirroredEpisodes(TrackEnv(SWITCHBACK, observation="sonar", config=TrackEnvConfig(ray_angles=(0.0, 10.0, 30.0))), 0.5)
    with pytest.raises(ValueError, match="share"):
        MirroredEpisodes(TrackEnv(SWITCHBACK, observation="sonar", config=TrackEnvConfig(ray_angles=SYMMETRIC_RAYS)), 1.5)
