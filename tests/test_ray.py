"""The Ray backend (``--ray``): the same results as the local run, a killed worker retried, a sweep
end to end. One local Ray instance (loopback only) serves every test of the session."""

import csv
import importlib.util
import json
import os
import signal
import sys
import threading
import time
from functools import partial
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from racing import distributed
from racing.agents.config import AgentConfig
from racing.agents.policy import SonarAgent
from racing.agents.sweep import SelectionRule, SweepRule, run_sweep
from racing.cli import app
from racing.evaluation.rollout import EpisodeCap, evaluate
from racing.perception.common.collect import CollectConfig, collect
from racing.shipped import SONAR_AGENT

pytestmark = pytest.mark.slow  # see pyproject.toml: python -m pytest -m "not slow"

runner = CliRunner()


@pytest.fixture(scope="session")
def ray_local():
    """``--ray auto``'s local instance, started once; every ``auto`` in the session reuses it."""
    if importlib.util.find_spec("ray") is None:
        pytest.skip("the ray extra is not installed")
    distributed.connect("auto")  # before anything imports ray: see connect
    import ray

    nodes = ray.nodes()
    assert [n["NodeManagerAddress"] for n in nodes] == ["127.0.0.1"]  # loopback, nowhere else
    yield ray
    ray.shutdown()
    distributed._connected = None


@pytest.fixture
def one_thread():
    """Torch on one thread here too, as in every Ray actor and pool worker: the same floats."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_ray_flag_without_ray_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    for args in (["evaluate", "--tracks", "meadow"], ["select-agent", str(SONAR_AGENT), "--tracks", "meadow"],
                 ["collect", "--out", str(tmp_path / "data")]):
        result = runner.invoke(app, [*args, "--ray", "auto"])
        assert result.exit_code == 2, result.output
        assert result.output.strip().splitlines() == ['error: --ray: Ray is not installed; install the ray extra: '
                                                      'pip install -e ".[ray]"']
    assert not (tmp_path / "data").exists()


def test_an_address_where_no_cluster_answers_is_one_line(monkeypatch):
    monkeypatch.setattr(distributed, "_connected", None)
    result = runner.invoke(app, ["evaluate", "--tracks", "meadow", "--ray", "127.0.0.1:1"])
    assert result.exit_code == 2
    assert result.output.startswith("error: --ray 127.0.0.1:1: no Ray cluster answers there (")
    assert len(result.output.strip().splitlines()) == 1
    result = runner.invoke(app, ["evaluate", "--tracks", "meadow", "--ray", "head-node"])
    assert result.output.strip() == "error: --ray head-node: give auto, HOST:PORT of a Ray head node or ray://HOST:PORT"


def test_evaluate_on_ray_writes_the_local_json(ray_local, tmp_path, one_thread):
    args = ["evaluate", "--tracks", "meadow,procedural:1000001", "--episodes", "2", "--max-laps", "1",
            "--max-seconds", "12", "--no-progress"]
    local = runner.invoke(app, [*args, "--workers", "1", "--json", str(tmp_path / "local.json")])
    on_ray = runner.invoke(app, [*args, "--ray", "auto", "--json", str(tmp_path / "ray.json")])
    assert local.exit_code == 0 and on_ray.exit_code == 0, local.output + on_ray.output
    document = json.loads((tmp_path / "ray.json").read_text())
    assert len(document["episodes"]) == 4 and document["episodes"][0]["distance_m"] > 50
    assert (tmp_path / "ray.json").read_text() == (tmp_path / "local.json").read_text()
    assert local.output.replace("local.json", "ray.json") == on_ray.output  # the same table


def test_connecting_elsewhere_once_connected_is_refused(ray_local):
    with pytest.raises(distributed.RayError, match="already connected with --ray auto"):
        distributed.connect("127.0.0.1:1")


class StallingAgent:
    """The shipped agent; while ``directory/armed`` exists, the first one to reach step 20 of an
    episode writes its process id to ``directory/pid`` and waits there, for the test to kill it."""

    def __init__(self, directory: Path) -> None:
        self.agent = SonarAgent.load(SONAR_AGENT)
        self.observation, self.env_config = self.agent.observation, self.agent.env_config
        self.directory = directory
        self.steps = 0

    def wrap_env(self, env):
        return self.agent.wrap_env(env)

    def reset(self) -> None:
        self.steps = 0
        self.agent.reset()

    def act(self, observation, info):
        self.steps += 1
        if self.steps == 20 and (self.directory / "armed").exists():
            try:
                claim = os.open(self.directory / "pid.tmp", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                claim = None  # another worker stalls already
            if claim is not None:
                os.write(claim, str(os.getpid()).encode())
                os.close(claim)
                os.replace(self.directory / "pid.tmp", self.directory / "pid")
                deadline = time.monotonic() + 120
                while (self.directory / "armed").exists() and time.monotonic() < deadline:
                    time.sleep(0.02)
        return self.agent.act(observation, info)


def test_a_killed_worker_loses_only_its_task(ray_local, tmp_path, one_thread):
    tracks, cap = ["meadow"], EpisodeCap(max_laps=1, max_sim_time_s=8.0)
    make = partial(StallingAgent, tmp_path)
    expected = evaluate(make, tracks, 3, seed=5, cap=cap, workers=1, progress=False)
    (tmp_path / "armed").touch()
    found = {}
    run = threading.Thread(target=lambda: found.update(results=evaluate(make, tracks, 3, 5, cap, workers=2,
                                                                          progress=False, ray="auto")))
    run.start()
    deadline = time.monotonic() + 180
    while not (tmp_path / "pid").exists() and run.is_alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    pid = int((tmp_path / "pid").read_text())
    assert pid != os.getpid()
    os.kill(pid, signal.SIGKILL)  # mid-episode: the worker's task is lost with it
    (tmp_path / "armed").unlink()
    run.join(timeout=300)
    assert not run.is_alive()
    assert found["results"] == expected


def test_collect_on_ray_writes_the_local_shards(ray_local, tmp_path, one_thread):
    config = CollectConfig(train_frames=40, dev_frames=20, test_frames=0, shard_rows=20, procedural_tracks=0,
                           train_tracks=("sweepfield",), dev_tracks=("meadow",), max_episode_steps=30)
    make = partial(SonarAgent.load, SONAR_AGENT)
    local = collect(make, config, tmp_path / "local", {"path": "shipped"}, workers=1, progress=False)
    on_ray = collect(make, config, tmp_path / "ray", {"path": "shipped"}, progress=False, ray="auto")
    assert len(on_ray["shards"]) == 3 and on_ray == local
    for entry in local["shards"]:
        assert (tmp_path / "ray" / entry["file"]).read_bytes() == (tmp_path / "local" / entry["file"]).read_bytes()


TINY_RECIPE = AgentConfig(total_steps=256, n_envs=2, n_steps=64, batch_size=128, n_epochs=1, eval_every_steps=128,
                          checkpoint_every_steps=256, eval_episodes=1, eval_max_laps=1,
                          eval_tracks=("procedural:1000000",))


def test_sweep_of_four_seeds_on_ray_then_resumed(ray_local, tmp_path, monkeypatch):
    rule = SweepRule(SelectionRule(tracks=("meadow",), max_seconds=6.0))
    result = run_sweep(TINY_RECIPE, [1, 2, 3, 4], rule, tmp_path, ray="auto", progress=False)
    with open(tmp_path / "table.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["seed"], r["steps"]) for r in rows] == [(str(s), str(n)) for s in (1, 2, 3, 4) for n in (128, 256)]
    assert sum(r["finalist"] == "True" for r in rows) == 4 and sum(r["winner"] == "True" for r in rows) == 1
    winner = next(r for r in rows if r["winner"] == "True")
    best = max((r for r in rows if r["finalist"] == "True"), key=lambda r: (float(r["mean_m"]), float(r["min_m"])))
    assert (float(winner["mean_m"]), float(winner["min_m"])) == (float(best["mean_m"]), float(best["min_m"]))
    assert result.winner == winner["checkpoint"]
    assert (tmp_path / "winner.zip").read_bytes() == (tmp_path / winner["checkpoint"]).read_bytes()
    for seed in (1, 2, 3, 4):  # every trial's files came back from its worker
        assert SonarAgent.load(tmp_path / f"seed-{seed}" / "last.zip").num_timesteps == 256
    monkeypatch.setattr("racing.agents.sweep._write_trial", lambda out, result, files: pytest.fail("trained again"))
    again = run_sweep(TINY_RECIPE, [1, 2, 3, 4], rule, tmp_path, ray="auto", progress=False)
    assert again.rows == result.rows and again.winner == result.winner
