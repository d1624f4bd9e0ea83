"""Every ``racing`` command in pipelines/*.sh parses against the CLI: its command exists, every option
is one the command has, and every option's value passes the option's checks. Nothing is run:
bash expands each command (with the script's own assignments and a value for each loop variable)
and click parses it."""

import re
import subprocess
from pathlib import Path

import pytest
import typer

from racing.cli import app

PIPELINES = Path(__file__).resolve().parents[1] / "pipelines"
LOOP_VALUES = 'weighting=gradient; spec="threshold 1.0 0.5"; set -- threshold 1.0 0.5'


def _commands(script: Path) -> list[str]:
    text = script.read_text().replace("\\\n", " ")
    return [line.strip() for line in text.splitlines() if re.match(r"\s*racing\s", line)]


def _expanded(script: Path, command: str) -> list[str]:
    assignments = "\n".join(line for line in script.read_text().replace("\\\n", " ").splitlines()
                            if re.match(r"[A-Za-z_]+\+?=", line))
    shell = f"{assignments}\n{LOOP_VALUES}\nprintf '%s\\0' {command.removeprefix('racing')}"
    found = subprocess.run(["bash", "-c", shell], capture_output=True, text=True, check=True, cwd=PIPELINES.parent)
    return found.stdout.split("\0")[:-1]


CASES = [(script, command) for script in sorted(PIPELINES.glob("*.sh")) for command in _commands(script)]


def test_the_pipelines_have_commands():
    assert len(CASES) > 30


@pytest.mark.parametrize("script, command", CASES, ids=lambda v: v.name if isinstance(v, Path) else None)
def test_a_pipeline_command_parses(script, command):
    args = _expanded(script, command)
    command_object, context = typer.main.get_command(app), None
    while args and args[0] in getattr(command_object, "commands", {}):  # a group: racing, tracks, telemetry
        context = command_object.context_class(command_object, info_name=command_object.name, parent=context)
        command_object, args = command_object.commands[args[0]], args[1:]
    try:
        command_object.make_context(command_object.name, list(args), parent=context)  # a bad option raises
    except typer.Exit as exit:  # an option's callback refused its value
        pytest.fail(f"{script.name}: {command}: exit {exit.exit_code}")
