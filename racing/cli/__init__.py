"""The ``racing`` command line: every command, by group. Each group's module parses its options,
calls the library and prints; :mod:`racing.cli.options` holds what they share."""

from __future__ import annotations

import typer

from racing.cli import agent, coupling, evaluate, perception, tracks

app = typer.Typer(help="A TORCS-style modular driving pipeline on a pybullet track simulator.", no_args_is_help=True)
app.add_typer(tracks.app, name="tracks")
app.command()(agent.bench)
app.command("train-agent")(agent.train_agent)
app.command("select-agent")(agent.select_agent)
app.command()(agent.sweep)
app.command()(evaluate.evaluate)
app.add_typer(evaluate.telemetry_app, name="telemetry")
app.command()(perception.collect)
app.command("plot-weightings")(perception.plot_weightings_command)
app.command("train-perception")(perception.train_perception_command)
app.command("evaluate-perception")(perception.evaluate_perception_command)
app.command("bench-pixels")(perception.bench_pixels)
app.command("train-coupled")(coupling.train_coupled_command)
app.command("evaluate-oracle")(coupling.evaluate_oracle_command)
app.command("plot-oracle")(coupling.plot_oracle_command)
