import pytest

from racing.agents.config import AgentConfig, ConfigError
from racing.agents.train import check_train_tracks, hyperparameters, make_train_vec_env, track_sources_per_env
from racing.envs.wrappers import MirroredEpisodes


def test_toml_round_trip_and_unknown_keys(tmp_path):
    path = tmp_path / "agent.toml"
    path.write_text('algorithm = "a2c"\nhidden_sizes = [32, 32]\ntrain_tracks = ["sweepfield"]\n')
    config = AgentConfig.from_toml(path)
    assert config.algorithm == "a2c" and config.hidden_sizes == (32, 32)
    assert AgentConfig.from_dict(config.to_dict()) == config
    path.write_text("learning_rat = 0.1\n")
    with pytest.raises(ConfigError, match=r"agent.toml: unknown key\(s\) \['learning_rat'\]"):
        AgentConfig.from_toml(path)
    path.write_text("total_steps = [\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        AgentConfig.from_toml(path)


@pytest.mark.parametrize("values, message", [
    ({"algorithm": "dqn"}, "algorithm must be one of"),
    ({"n_envs": 0}, "n_envs must be at least 1"),
    ({"hidden_sizes": []}, "hidden_sizes"),
    ({"train_tracks": [], "procedural": False}, "nothing to train on"),
    ({"procedural_style": "flowing+curvy"}, r"unknown style\(s\) \['curvy'\]"),
    ({"learning_rate_final": 0.0}, "learning rates must be positive"),
    ({"start_speed_max_mps": -1.0}, "start_speed_max_mps must be at least 0"),
    ({"start_braking_share": 1.5}, "start_braking_share must be in \\[0, 1\\]"),
    ({"target_kl": 0.0}, "target_kl must be positive or absent"),
    ({"tight_turn_radius_m": 0.0}, "tight_turn_radius_m must be positive"),
    ({"tyre_grip_floor_share": 1.2}, "tyre_grip_floor_share must be in \\(0, 1\\]"),
    ({"mirror_share": 1.5}, "mirror_share must be in \\[0, 1\\]"),
    ({"full_steer_below_mps": -5.0}, "full_steer_below_mps must be at least 0"),
    ({"mirror_share": 0.5, "ray_angles": [0.0, 10.0, 30.0]}, "mirror_share and mirror_symmetric need ray angles symmetric"),
    ({"mirror_symmetric": True, "ray_angles": [-10.0, 0.0, 30.0]}, "need ray angles symmetric"),
])
def test_bad_values_are_named(values, message):
    with pytest.raises(ConfigError, match=message):
        AgentConfig.from_dict(values, "test")


def test_dev_and_test_tracks_are_never_trained_on():
    check_train_tracks(AgentConfig(train_tracks=("sweepfield",)))
    for held_out in ("meadow", "switchback", "monza"):
        with pytest.raises(ConfigError, match="train only on train tracks"):
            check_train_tracks(AgentConfig(train_tracks=(held_out,)))


def test_procedural_share_splits_the_envs():
    sources = track_sources_per_env(AgentConfig(n_envs=8, procedural=True, procedural_tracks=3))
    assert sources.count(["sweepfield"]) == 4
    assert sources.count(["procedural:0", "procedural:1", "procedural:2"]) == 4
    assert track_sources_per_env(AgentConfig(n_envs=2)) == [["sweepfield"], ["sweepfield"]]


def test_procedural_styles_take_the_pool_seeds_in_turn():
    pool = AgentConfig(procedural=True, procedural_tracks=5, procedural_style="flowing+circuit").procedural_pool()
    assert pool == ["procedural:0", "procedural:circuit:1", "procedural:2", "procedural:circuit:3", "procedural:4"]
    mixed = AgentConfig(procedural=True, procedural_tracks=2, procedural_style="mixed").procedural_pool()
    assert mixed == ["procedural:0", "procedural:technical:1"]


def test_learning_rate_anneals_linearly_when_a_final_rate_is_given():
    constant = hyperparameters(AgentConfig(learning_rate=3e-4))["learning_rate"]
    assert constant == 3e-4
    schedule = hyperparameters(AgentConfig(learning_rate=3e-4, learning_rate_final=3e-5))["learning_rate"]
    assert schedule(1.0) == pytest.approx(3e-4) and schedule(0.5) == pytest.approx(1.65e-4)
    assert schedule(0.0) == pytest.approx(3e-5)


def test_target_kl_reaches_ppo_and_stays_off_by_default():
    assert hyperparameters(AgentConfig())["target_kl"] is None
    assert hyperparameters(AgentConfig(target_kl=0.01))["target_kl"] == 0.01
    assert "target_kl" not in hyperparameters(AgentConfig(algorithm="a2c", target_kl=0.01))


def test_mirror_share_wraps_every_training_env_and_stays_off_by_default():
    def wrapped(config: AgentConfig) -> list[bool]:
        vec_env = make_train_vec_env(config)
        return [isinstance(monitor.env, MirroredEpisodes) for monitor in vec_env.venv.envs]

    assert wrapped(AgentConfig(n_envs=2, mirror_share=0.5)) == [True, True]
    assert wrapped(AgentConfig(n_envs=2)) == [False, False]


def test_speed_sensitive_steering_reaches_the_env_and_stays_off_by_default():
    assert AgentConfig().env_config().full_steer_below_mps == 0.0
    assert AgentConfig(full_steer_below_mps=10.0).env_config().full_steer_below_mps == 10.0
