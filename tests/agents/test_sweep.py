import json

import pytest
from typer.testing import CliRunner

from racing.agents.config import AgentConfig
from racing.agents.sweep import QualifyRule, SelectionRule, SweepError, SweepRule, _table, parse_seeds, run_sweep
from racing.cli import app

TINY_RECIPE = AgentConfig(total_steps=256, n_envs=2, n_steps=64, batch_size=128, n_epochs=1, eval_every_steps=128,
                          checkpoint_every_steps=256, eval_episodes=1, eval_max_laps=1,
                          eval_tracks=("procedural:1000000",))


def test_seeds_are_ranges_or_lists():
    assert parse_seeds("1-8") == list(range(1, 9))
    assert parse_seeds("1,3, 5") == [1, 3, 5] and parse_seeds("0-2,9") == [0, 1, 2, 9]
    for bad, problem in (("8-1", "low to high"), ("a", "not a seed"), ("1,1-2", "given twice"), ("-2", "not a seed"),
                         ("", "not a seed")):
        with pytest.raises(SweepError, match=problem):
            parse_seeds(bad)


def write_rule(tmp_path, text: str):
    path = tmp_path / "rule.toml"
    path.write_text(text)
    return path


def test_rule_file_is_checked_and_never_selects_on_test_tracks(tmp_path):
    rule = SweepRule.from_toml(write_rule(tmp_path, '[selection]\ntracks = "split:dev,procedural:1000001"\n'
                                                    'min_step = 128\n[qualify]\ntracks = ["procedural:7"]\n'
                                                    'incumbent = "agent.zip"\nmin_share = 0.9\n'))
    assert rule.selection.tracks == ("Meadow", "procedural:1000001") and rule.selection.min_step == 128
    assert rule.qualify == QualifyRule(tracks=("procedural:7",), incumbent="agent.zip", min_share=0.9)
    for text, problem in (
            ('[selection]\ntracks = "meadow,monza"\n', r"selection.tracks: monza: a test track cannot select"),
            ('[selection]\ntracks = "split:test"\n', r"a test track cannot select"),
            ('[selection]\ntracks = "meadow"\n[qualify]\ntracks = "meadow"\nincumbent = "a.zip"\n',
             r"qualify.tracks: must be a fresh set, none of the selection tracks, but meadow are both"),
            ('[selection]\ntracks = "meadow"\nepisodes = 0\n', r"selection.episodes: must be positive"),
            ('[selection]\ntracks = "meadow"\nmin_step = 9\nmax_step = 2\n', r"selection.max_step: must be at least"),
            ('[selection]\ntracks = "meadow"\nbest = "mean"\n', r"selection.best: unknown key"),
            ('[selection]\ntracks = "meadow"\n[qualify]\ntracks = "procedural:7"\n', r"qualify.incumbent: must name"),
            ('[selection]\ntracks = 3\n', r"selection.tracks: must be a list of track sources"),
            ('[selection]\ntracks = "nowhere"\n', r"selection.tracks: nowhere"),
            ("[selection\n", "not valid TOML")):
        with pytest.raises(SweepError, match=problem):
            SweepRule.from_toml(write_rule(tmp_path, text))
    with pytest.raises(SweepError, match="no such rule file"):
        SweepRule.from_toml(tmp_path / "missing.toml")


def trial(seed: int, finalist_mean: float, fresh_mean: float | None, fresh_lapped: int = 5) -> dict:
    checkpoints = [{"path": f"evaluated/step-{n:09d}.zip", "num_timesteps": n, "mean_m": m, "min_m": 10.0,
                    "tracks_lapped": 1, "tracks": 2, "track_means_m": [m, m]}
                   for n, m in ((100, finalist_mean - 50.0), (200, finalist_mean))]
    fresh = None if fresh_mean is None else {**checkpoints[1], "mean_m": fresh_mean, "tracks_lapped": fresh_lapped}
    return {"seed": seed, "checkpoints": checkpoints, "finalist": checkpoints[1]["path"], "fresh": fresh}


def test_the_winner_is_the_best_qualifier_on_the_selection_set():
    rule = SweepRule(SelectionRule(tracks=("meadow",)),
                     QualifyRule(tracks=("procedural:7",), incumbent="agent.zip", min_share=0.97))
    incumbent = {"mean_m": 1000.0, "tracks_lapped": 10}
    trials = [trial(1, 900.0, 960.0, 10),  # best on selection, but 96% of the incumbent on the fresh set
              trial(2, 800.0, 970.0, 10),  # qualifies: 97% of the mean and 10 of 10 lapped
              trial(3, 850.0, 1200.0, 9),  # the best fresh mean, but 9 lapped < 97% of 10
              trial(4, 700.0, 990.0, 10)]  # qualifies, below seed 2 on the selection set
    rows, winner = _table(trials, incumbent, rule)
    assert winner == "seed-2/evaluated/step-000000200.zip"
    finalists = {r["seed"]: r["qualifies"] for r in rows if r["finalist"]}
    assert finalists == {1: False, 2: True, 3: False, 4: True}
    assert [r["winner"] for r in rows].count(True) == 1 and len(rows) == 8
    assert all(r["qualifies"] is None and r["fresh_mean_m"] is None for r in rows if not r["finalist"])
    # without a [qualify] table the best finalist wins
    assert _table(trials, None, SweepRule(rule.selection))[1] == "seed-1/evaluated/step-000000200.zip"


def test_sweep_command_refuses_a_test_track_before_anything_is_written(tmp_path):
    config = tmp_path / "recipe.toml"
    config.write_text("total_steps = 256\n")
    rule = write_rule(tmp_path, '[selection]\ntracks = "meadow,spa"\n')
    out = tmp_path / "sweep"
    result = CliRunner().invoke(app, ["sweep", "--config", str(config), "--seeds", "1-2", "--rule", str(rule),
                                      "--out", str(out)])
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [f"error: {rule}: selection.tracks: spa: a test track cannot "
                                                  "select a checkpoint (it must stay held out)"]
    assert not out.exists()


@pytest.mark.slow
def test_a_local_sweep_resumes_and_keeps_its_rule(tmp_path, monkeypatch):
    rule = SweepRule(SelectionRule(tracks=("meadow",), max_seconds=6.0, min_step=200))
    (tmp_path / ".seed-7.partial").mkdir(parents=True)  # a trial killed while its files were written
    (tmp_path / ".seed-7.partial" / "last.zip").write_bytes(b"cut off")
    result = run_sweep(TINY_RECIPE, [7], rule, tmp_path, progress=False)
    assert [r["steps"] for r in result.rows] == [256]  # the window skips step 128
    assert result.winner == "seed-7/evaluated/step-000000256.zip" and (tmp_path / "winner.zip").is_file()
    assert not (tmp_path / ".seed-7.partial").exists()
    assert json.loads((tmp_path / "sweep.json").read_text())["rule"]["selection"]["min_step"] == 200
    monkeypatch.setattr("racing.agents.sweep.Trial.__call__", lambda self, seed: pytest.fail(f"seed {seed} again"))
    assert run_sweep(TINY_RECIPE, [7], rule, tmp_path, progress=False).rows == result.rows
    changed = SweepRule(SelectionRule(tracks=("meadow",), max_seconds=6.0, min_step=0))
    with pytest.raises(SweepError, match="was swept with a different rule; a rule is fixed before any score"):
        run_sweep(TINY_RECIPE, [7], changed, tmp_path, progress=False)
