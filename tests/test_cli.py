import json

from typer.testing import CliRunner

from racing.cli import app
from tests.conftest import REAL_TRACKS

runner = CliRunner()


def test_tracks_list_names_every_split():
    result = runner.invoke(app, ["tracks", "list"])
    assert result.exit_code == 0
    for name in ("Sweepfield", "Meadow", "Harbour", "Switchback", "Monza"):
        assert name in result.output
    assert "anticlockwise" in result.output and "clockwise" in result.output


def test_tracks_show_writes_png(tmp_path):
    out = tmp_path / "meadow.png"
    result = runner.invoke(app, ["tracks", "show", "meadow", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_import_real_circuit_and_reject_suzuka(tmp_path):
    out = tmp_path / "spielberg.json"
    result = runner.invoke(app, ["tracks", "import", str(REAL_TRACKS / "Spielberg.csv"), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert json.loads(out.read_text())["name"] == "Spielberg"
    bad = tmp_path / "suzuka.json"
    result = runner.invoke(app, ["tracks", "import", str(REAL_TRACKS / "Suzuka.csv"), "--out", str(bad)])
    assert result.exit_code == 2
    assert "centre line crosses itself" in result.output
    assert not bad.exists()


def test_bad_track_file_exits_non_zero_without_traceback(tmp_path):
    broken = tmp_path / "broken.json"
    broken.write_text('{"format": "racing-track", "version": 1}')
    result = runner.invoke(app, ["tracks", "show", str(broken), "--out", str(tmp_path / "x.png")])
    assert result.exit_code == 2
    assert "broken.json" in result.output and "missing" in result.output
    assert "Traceback" not in result.output


def test_generate_is_seeded(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for path in (a, b):
        assert runner.invoke(app, ["tracks", "generate", "--seed", "11", "--out", str(path)]).exit_code == 0
    assert a.read_text() == b.read_text()


def test_bench_runs_and_reports_the_breakdown():
    result = runner.invoke(app, ["bench", "--steps", "1000", "--repeats", "1", "--modes", "sonar"])
    assert result.exit_code == 0, result.output
    line = next(l for l in result.output.splitlines() if l.startswith("sonar"))
    assert float(line.split()[1]) > 0
