import math

import numpy as np
import pytest

from racing.envs.scripted import centre_line_action
from racing.envs.track_env import TrackEnv, TrackEnvConfig
from racing.sim.client import direct_client
from racing.sim.sensors import UNIFORM_RAY_ANGLES_DEG, Sonar, TrackLocator
from racing.sim.world import TrackWorld, TrackWorlds, WorldConfig
from racing.tracks.catalog import procedural_track

SOURCES = ("procedural:circuit:3", "procedural:tightening:3")  # both laid around the origin: they cross


@pytest.fixture(scope="module")
def tracks():
    return [procedural_track(3, "circuit"), procedural_track(3, "tightening")]


def poses(track, count=60):
    """Poses along the lap, off the centre line and askew, so the rays reach far."""
    for i in np.linspace(0, track.n_points, count, endpoint=False).astype(int):
        x, y = track.xy_m[i] + 2.5 * track.normal[i]
        yield float(x), float(y), math.atan2(track.tangent[i][1], track.tangent[i][0]) + 0.3


def readings(world, track):
    sonar = Sonar(world, UNIFORM_RAY_ANGLES_DEG, max_range_m=200.0)
    return [sonar.read(*pose) for pose in poses(track)]


def test_a_kept_world_reads_what_a_fresh_world_reads_and_a_parked_one_is_not_seen(tracks):
    fresh = [readings(TrackWorld(t, direct_client(), WorldConfig(), visuals=False), t) for t in tracks]
    client = direct_client()
    both = [TrackWorld(t, client, WorldConfig(), visuals=False) for t in tracks]
    assert readings(both[0], tracks[0]) != fresh[0]  # unparked, the other track's walls stop rays
    client.disconnect()
    worlds = TrackWorlds(direct_client(), WorldConfig(), visuals=False, max_kept=32)
    seen = {}
    for k in (0, 1, 0, 1, 1, 0):
        world = worlds.activate(SOURCES[k], tracks[k])
        assert seen.setdefault(k, world) is world  # built once, then switched to
        assert readings(world, tracks[k]) == fresh[k]


def test_past_the_limit_the_client_is_reset_so_it_holds_no_more_than_max_kept_worlds(tracks):
    client = direct_client()
    worlds = TrackWorlds(client, WorldConfig(), visuals=False, max_kept=1)
    first = worlds.activate(SOURCES[0], tracks[0])
    bodies = client.getNumBodies()
    worlds.activate(SOURCES[1], tracks[1])
    assert client.getNumBodies() == bodies  # the first world went with the reset, not parked beside
    again = worlds.activate(SOURCES[0], tracks[0])
    assert again is not first  # rebuilt
    assert readings(again, tracks[0]) == readings(TrackWorld(tracks[0], direct_client(), WorldConfig(),
                                                             visuals=False), tracks[0])


def test_a_world_not_kept_is_removed_once_another_is_driven(tracks):
    client = direct_client()
    worlds = TrackWorlds(client, WorldConfig(), visuals=False, max_kept=32)
    worlds.activate("procedural:123", tracks[0], keep=False)  # a fresh seed's track, driven once
    world = worlds.activate(SOURCES[1], tracks[1])
    assert client.getNumBodies() == 1 and readings(world, tracks[1]) == readings(
        TrackWorld(tracks[1], direct_client(), WorldConfig(), visuals=False), tracks[1])


def test_locators_share_their_world_s_tables_but_not_their_state(tracks):
    world = TrackWorld(tracks[0], direct_client(), WorldConfig(), visuals=False)
    a, b, plain = TrackLocator.on(world), TrackLocator.on(world), TrackLocator(tracks[0], world.drivable_left_m,
                                                                              world.drivable_right_m)
    assert a._x is b._x and a._x == plain._x and a._heading == plain._heading
    a.reset(10, *tracks[0].xy_m[10], 0.0)
    assert b.index == 0 and a.index == 10


def drive(env, seed, actions=None):
    """From a fixed start, the centre-line driver's actions, or ``actions`` replayed: every
    observation and info, the actions and the track driven."""
    obs, info = env.reset(seed=seed, options={"start_s_m": 150.0, "start_lateral_m": 1.0,
                                              "start_yaw_offset_rad": 0.05, "start_speed_mps": 12.0})
    record, driven = [(obs.tolist(), info)], []
    for k in range(150):
        action = centre_line_action(info) if actions is None else actions[k]
        obs, reward, terminated, truncated, info = env.step(action)
        record.append((obs.tolist(), reward, info))
        driven.append(action)
        if terminated or truncated:
            break
    return env.unwrapped.track.source, record, driven


@pytest.mark.parametrize("kept_worlds", [1, TrackEnvConfig().kept_worlds])
def test_an_env_switching_tracks_drives_each_as_a_fresh_env_does(kept_worlds):
    env = TrackEnv(track=list(SOURCES), config=TrackEnvConfig(kept_worlds=kept_worlds))
    fresh = {source: TrackEnv(track=source) for source in SOURCES}
    driven = []
    for seed in range(40):
        source, record, actions = drive(env, seed)
        if driven and driven[-1] == source:
            continue  # only the episodes right after a switch
        driven.append(source)
        assert len(record) == 151  # 150 steps on the track: rays near and far
        assert record == drive(fresh[source], seed, actions)[1], (seed, source)
        if len(driven) == 5:
            break
    assert len(driven) == 5  # four switches, each compared
