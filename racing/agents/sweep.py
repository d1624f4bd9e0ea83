"""``racing sweep``: train seeds of one recipe and choose an agent by a rule fixed before any score.

This is the model cards' way of choosing (``models/sonar-agent/README.md``, "How it was chosen")
as one command. Every seed is a trial: train with every evaluated policy kept, score each kept
checkpoint in the rule's step window on the selection tracks, and take the best mean there as the
seed's finalist; with a ``[qualify]`` table the finalist is also driven on a fresh set of tracks
and qualifies at ``min_share`` of an incumbent's mean and laps there. The winner is the best
qualifier on the selection set, copied to ``OUT/winner.zip``; ``OUT/table.csv`` has every seed
and checkpoint.

The rule is a TOML file (``[selection]``, optional ``[qualify]``, the fields of
:class:`TrackSet` and :class:`QualifyRule`). The first run records the recipe and the rule in
``OUT/sweep.json`` and a re-run must give the same ones: a rule cannot be changed once scores
were seen. A finished trial is its directory ``OUT/seed-N`` (written in full, then renamed into
place), so a re-run skips it; an unfinished one is trained again from the start, so each seed's
result is what an uninterrupted run gives. With ``--ray`` the trials are one-CPU Ray tasks and
their files come back to this process; without it they run here one after the other.

A :class:`SweepDriving` says how the seeds are trained and their checkpoints driven while
scored: on the true sonar by default (:data:`TRUE_SONAR`); the CLI's ``--sonar-source oracle``
passes the pixel pipeline's (training on the Oracle's rays, scoring from pixels), which lives in
``racing.coupling.drivers``. Its name is recorded with the recipe and the rule.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import tempfile
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

from tqdm import tqdm

from racing.agents.checkpoint import copy_checkpoint
from racing.agents.config import AgentConfig
from racing.agents.policy import SonarAgent
from racing.agents.select import CheckpointScore, best_checkpoint, score_checkpoints
from racing.agents.train import TrainingEnvs, TrainingResult, check_resume, check_train_tracks, train_agent
from racing.atomic import atomic_write_text
from racing.configuration import ConfigError, check_fields, from_dict, non_negative, positive, require, to_dict
from racing.errors import RacingError
from racing.evaluation.rollout import Driver, EpisodeCap
from racing.tracks.catalog import selection_tracks
from racing.tracks.errors import TrackError

FORMAT = "racing-sweep"


@dataclass(frozen=True)
class SweepDriving:
    """How a sweep trains its seeds and drives checkpoints while scoring them (both picklable,
    for Ray workers)."""

    name: str  # recorded in sweep.json: a re-run must drive the same way
    envs: TrainingEnvs  # what the training envs sense
    make_driver: Callable[[Path], Driver]  # a checkpoint's path to its driver, as for score_checkpoints

    def train(self, config: AgentConfig, out_dir: str | Path, resume: str | Path | None = None,
              progress: bool = True) -> TrainingResult:
        return train_agent(config, out_dir, resume, progress, self.envs)


TRUE_SONAR = SweepDriving("true", TrainingEnvs(), SonarAgent.load)


class SweepError(RacingError, ValueError):
    """A sweep that cannot run as asked; the message names the input and the problem."""


@dataclass(frozen=True)
class TrackSet:
    """Tracks to drive checkpoints on, as for ``select-agent --tracks`` (never a test track)."""

    tracks: tuple[str, ...]
    episodes: int = 1
    seed: int = 0  # episode k of every track uses seed + k
    max_laps: int = 1
    max_seconds: float = 1200.0

    def __post_init__(self) -> None:
        check_fields(self)
        require(bool(self.tracks), "tracks", "must name at least one track")
        positive(self, "episodes", "max_laps", "max_seconds")
        non_negative(self, "seed")

    @property
    def cap(self) -> EpisodeCap:
        return EpisodeCap(max_laps=self.max_laps, max_sim_time_s=self.max_seconds)


@dataclass(frozen=True)
class SelectionRule(TrackSet):
    min_step: int = 0  # score the kept checkpoints from this step
    max_step: int | None = None  # to this one (all by default)

    def __post_init__(self) -> None:
        super().__post_init__()
        non_negative(self, "min_step")
        require(self.max_step is None or self.max_step >= self.min_step, "max_step",
                f"must be at least min_step ({self.min_step}), not {self.max_step}")


@dataclass(frozen=True)
class QualifyRule(TrackSet):
    incumbent: str = ""  # the agent checkpoint to beat, driven on these tracks with the same seeds
    min_share: float = 0.97  # of the incumbent's mean distance and of its tracks lapped

    def __post_init__(self) -> None:
        super().__post_init__()
        require(bool(self.incumbent), "incumbent", "must name an agent checkpoint")
        positive(self, "min_share")


@dataclass(frozen=True)
class SweepRule:
    selection: SelectionRule
    qualify: QualifyRule | None = None

    def __post_init__(self) -> None:
        check_fields(self)
        if self.qualify is not None:
            shared = sorted(set(self.selection.tracks) & set(self.qualify.tracks))
            require(not shared, "qualify.tracks", f"must be a fresh set, none of the selection tracks, but "
                                                  f"{', '.join(shared)} are both")

    @classmethod
    def from_toml(cls, path: str | Path) -> "SweepRule":
        """The rule in ``path``, its track lists expanded and checked: no test track."""
        path = Path(path)
        try:
            values = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise SweepError(f"{path}: no such rule file") from None
        except IsADirectoryError:
            raise SweepError(f"{path}: is a directory, not a rule file") from None
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
            raise SweepError(f"{path}: not valid TOML: {err}") from None
        try:
            values = {table: ({**entries, "tracks": expand_tracks(entries.get("tracks"), table)}
                              if isinstance(entries, dict) and "tracks" in entries else entries)
                      for table, entries in values.items()}
            return from_dict(cls, values)
        except ConfigError as err:
            raise SweepError(f"{path}: {err}") from None


def expand_tracks(spec, key: str) -> list[str]:
    """A list of track sources, or one comma-separated string, with ``split:NAME`` expanded as
    ``select-agent --tracks`` expands it; a test track is refused."""
    if isinstance(spec, list) and all(isinstance(item, str) for item in spec):
        spec = ",".join(spec)
    if not isinstance(spec, str):
        raise ConfigError(f"{key}.tracks", f"must be a list of track sources or one comma-separated string, "
                                           f"not {spec!r}")
    try:
        return selection_tracks(spec)
    except TrackError as err:
        raise ConfigError(f"{key}.tracks", str(err)) from None


def parse_seeds(spec: str) -> list[int]:
    """``1-8``, ``1,3,5`` or both (``1-4,9``): distinct seeds of at least 0, in the order given."""
    seeds: list[int] = []
    for part in (p.strip() for p in spec.split(",")):
        low, dash, high = part.partition("-")
        try:
            first, last = int(low), int(high if dash else low)
        except ValueError:
            raise SweepError(f"--seeds {spec}: {part!r} is not a seed or a range like 1-8") from None
        if first < 0 or last < first:
            raise SweepError(f"--seeds {spec}: {part!r} must be seeds of at least 0, low to high")
        seeds += range(first, last + 1)
    if len(set(seeds)) != len(seeds):
        raise SweepError(f"--seeds {spec}: a seed is given twice")
    return seeds


def _drive(paths: Sequence[Path], tracks: TrackSet, driving: SweepDriving, workers: int | None,
           ray: str | None = None):
    return score_checkpoints(paths, tracks.tracks, tracks.episodes, tracks.seed, tracks.cap, workers,
                             progress=False, ray=ray, make_driver=driving.make_driver)


class Trial:
    """One seed, trained and scored in a temporary directory: its result and every file it wrote
    (so a Ray worker on another node needs no disk shared with this process)."""

    def __init__(self, config: AgentConfig, rule: SweepRule, driving: SweepDriving = TRUE_SONAR,
                 resume: Path | None = None) -> None:
        self.config = config
        self.rule = rule
        self.driving = driving
        self.resume = resume

    def __call__(self, seed: int) -> tuple[dict, dict[str, bytes]]:
        select = self.rule.selection
        with tempfile.TemporaryDirectory(prefix=f"racing-sweep-{seed}-") as tmp:
            out = Path(tmp)
            self.driving.train(replace(self.config, seed=seed, keep_eval_checkpoints=True), out, self.resume,
                               progress=False)
            kept = [p for p in sorted((out / "evaluated").glob("step-*.zip"))
                    if select.min_step <= int(p.stem.split("-")[1]) <= (select.max_step or float("inf"))]
            scores = _drive(kept, select, self.driving, workers=1)
            result = {"seed": seed, "checkpoints": [s.to_dict(s.path.relative_to(out).as_posix())
                                                    for s in scores], "finalist": None, "fresh": None}
            if scores:
                finalist = best_checkpoint(scores)
                result["finalist"] = finalist.path.relative_to(out).as_posix()
                if self.rule.qualify is not None:
                    fresh, = _drive([finalist.path], self.rule.qualify, self.driving, workers=1)
                    result["fresh"] = fresh.to_dict(result["finalist"])
            files = {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
        return result, files


def _write_trial(out: Path, result: dict, files: dict[str, bytes]) -> None:
    """The trial's files under ``out/seed-N``, all or none: written beside it, then renamed."""
    final = out / f"seed-{result['seed']}"
    partial = out / f".seed-{result['seed']}.partial"
    shutil.rmtree(partial, ignore_errors=True)
    for name, data in files.items():
        (partial / name).parent.mkdir(parents=True, exist_ok=True)
        (partial / name).write_bytes(data)
    (partial / "trial.json").write_text(json.dumps(result, indent=1) + "\n")
    partial.rename(final)


def _read_trial(out: Path, seed: int) -> dict | None:
    """A finished trial's result, or None if it has not finished."""
    path = out / f"seed-{seed}" / "trial.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise SweepError(f"{path}: not a trial record (not JSON); remove {path.parent} to train seed {seed} "
                         "again") from None


def _check_recorded(out: Path, document: dict) -> None:
    """``out/sweep.json`` written on the first run; a re-run must have the same recipe and rule."""
    path = out / "sweep.json"
    if not path.exists():
        atomic_write_text(path, json.dumps(document, indent=1) + "\n")
        return
    try:
        recorded = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise SweepError(f"{path}: not a sweep record (not JSON); sweep into a new --out") from None
    if not isinstance(recorded, dict) or recorded.get("format") != FORMAT:
        raise SweepError(f"{path}: not a sweep record; sweep into a new --out")
    for key, what in (("config", "recipe"), ("rule", "rule"), ("sonar_source", "--sonar-source"),
                      ("resume", "--resume")):
        if recorded.get(key, TRUE_SONAR.name if key == "sonar_source" else None) != document[key]:
            raise SweepError(f"{path}: {out} was swept with a different {what}; "
                             f"a rule is fixed before any score is seen: sweep into a new --out")


def _qualifies(fresh: dict | None, incumbent: dict | None, rule: QualifyRule | None) -> bool | None:
    if rule is None:
        return None
    return (fresh is not None and fresh["mean_m"] >= rule.min_share * incumbent["mean_m"]
            and fresh["tracks_lapped"] >= rule.min_share * incumbent["tracks_lapped"])


TABLE_FIELDS = ("seed", "checkpoint", "steps", "mean_m", "min_m", "tracks_lapped", "finalist", "fresh_mean_m",
                "fresh_tracks_lapped", "qualifies", "winner")


@dataclass(frozen=True)
class SweepResult:
    trials: list[dict]  # per seed: its checkpoints' scores, its finalist and the finalist's fresh score
    incumbent: dict | None  # the incumbent's score on the fresh set
    winner: str | None  # seed-N/evaluated/step-M.zip, under the sweep's directory
    rows: list[dict]  # the table, a row per seed and checkpoint


def _table(trials: list[dict], incumbent: dict | None, rule: SweepRule) -> tuple[list[dict], str | None]:
    candidates = {}
    for trial in trials:
        if trial["finalist"] is not None and _qualifies(trial["fresh"], incumbent, rule.qualify) is not False:
            finalist = next(c for c in trial["checkpoints"] if c["path"] == trial["finalist"])
            candidates[f"seed-{trial['seed']}/{trial['finalist']}"] = CheckpointScore.from_dict(finalist)
    winner = None
    if candidates:
        best = best_checkpoint(list(candidates.values()))
        winner = next(name for name, score in candidates.items() if score is best)
    rows = []
    for trial in trials:
        fresh = trial["fresh"] or {}
        for c in trial["checkpoints"]:
            name = f"seed-{trial['seed']}/{c['path']}"
            is_finalist = c["path"] == trial["finalist"]
            qualifies = _qualifies(trial["fresh"], incumbent, rule.qualify) if is_finalist else None
            rows.append({"seed": trial["seed"], "checkpoint": name, "steps": c["num_timesteps"],
                         "mean_m": c["mean_m"], "min_m": c["min_m"], "tracks_lapped": c["tracks_lapped"],
                         "finalist": is_finalist, "fresh_mean_m": fresh.get("mean_m") if is_finalist else None,
                         "fresh_tracks_lapped": fresh.get("tracks_lapped") if is_finalist else None,
                         "qualifies": qualifies, "winner": name == winner})
    return rows, winner


def _write_table(path: Path, rows: list[dict]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, TABLE_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: "" if v is None else v for k, v in row.items()} for row in rows)
    atomic_write_text(path, buffer.getvalue())


def _describe_trial(trial: dict, incumbent: dict | None, rule: SweepRule) -> str:
    if trial["finalist"] is None:
        return f"seed {trial['seed']}: no kept checkpoint in the rule's step window"
    finalist = next(c for c in trial["checkpoints"] if c["path"] == trial["finalist"])
    text = (f"seed {trial['seed']}: finalist {finalist['num_timesteps']:,} steps of {len(trial['checkpoints'])}, "
            f"{finalist['mean_m']:.0f} m, {finalist['tracks_lapped']}/{finalist['tracks']} lapped on the selection set")
    if rule.qualify is not None:
        fresh = trial["fresh"]
        verdict = "qualifies" if _qualifies(fresh, incumbent, rule.qualify) else "does not qualify"
        text += (f"; fresh set {fresh['mean_m']:.0f} m ({fresh['mean_m'] / max(incumbent['mean_m'], 1e-9):.1%} of "
                 f"the incumbent's), {fresh['tracks_lapped']} lapped: {verdict}")
    return text


def run_sweep(config: AgentConfig, seeds: Sequence[int], rule: SweepRule, out_dir: str | Path,
              ray: str | None = None, progress: bool = True, driving: SweepDriving = TRUE_SONAR,
              resume: str | Path | None = None) -> SweepResult:
    """Every seed's trial (those already in ``out_dir`` skipped), the table and the winner; with
    ``resume``, every seed fine-tunes that checkpoint to the recipe's total steps."""
    out = Path(out_dir)
    check_train_tracks(config)
    resume = None if resume is None else Path(resume)
    if resume is not None:
        check_resume(config, resume)  # a CheckpointError now, not in every trial
    if rule.qualify is not None:
        SonarAgent.load(rule.qualify.incumbent)  # a CheckpointError now, not after the training
    if ray is not None:
        from racing.distributed import connect, on_actors

        connect(ray)  # before anything is written: an address where nothing answers is one line
    out.mkdir(parents=True, exist_ok=True)
    _check_recorded(out, {"format": FORMAT, "config": json.loads(json.dumps(config.to_dict())),
                          "rule": json.loads(json.dumps(to_dict(rule))), "sonar_source": driving.name,
                          "resume": None if resume is None else str(resume)})
    incumbent = None
    if rule.qualify is not None:
        path = out / "incumbent.json"
        if path.is_file():
            incumbent = json.loads(path.read_text())
        else:
            score, = _drive([Path(rule.qualify.incumbent)], rule.qualify, driving, workers=None, ray=ray)
            incumbent = score.to_dict(rule.qualify.incumbent)
            atomic_write_text(path, json.dumps(incumbent, indent=1) + "\n")
    trials = {seed: _read_trial(out, seed) for seed in seeds}
    todo = [seed for seed, trial in trials.items() if trial is None]
    bar = tqdm(total=len(seeds), initial=len(seeds) - len(todo), desc="trials", unit="seed", disable=not progress)

    def finished(result: dict) -> None:
        trials[result["seed"]] = result
        bar.update()
        if progress:
            tqdm.write(_describe_trial(result, incumbent, rule))
        best = [t for t in trials.values() if t is not None and t["finalist"] is not None]
        if best:
            top = max((c for t in best for c in t["checkpoints"] if c["path"] == t["finalist"]),
                      key=lambda c: (c["mean_m"], c["min_m"]))
            bar.set_postfix_str(f"best finalist {top['mean_m']:.0f} m")

    try:
        if ray is not None:
            for _, (result, files) in on_actors(ray, Trial, (config, rule, driving, resume), todo):
                _write_trial(out, result, files)
                finished(result)
        else:
            trial = Trial(config, rule, driving, resume)
            for seed in todo:
                result, files = trial(seed)
                _write_trial(out, result, files)
                finished(result)
    finally:
        bar.close()
    done = [trials[seed] for seed in seeds]
    rows, winner = _table(done, incumbent, rule)
    _write_table(out / "table.csv", rows)
    if winner is not None:
        copy_checkpoint(out / winner, out / "winner.zip")
    else:
        (out / "winner.zip").unlink(missing_ok=True)
    atomic_write_text(out / "result.json", json.dumps({"seeds": list(seeds), "incumbent": incumbent,
                                                       "winner": winner}, indent=1) + "\n")
    return SweepResult(done, incumbent, winner, rows)


def summary(result: SweepResult, rule: SweepRule) -> str:
    """What ``racing sweep`` prints: each seed's finalist, and the winner."""
    lines = [_describe_trial(trial, result.incumbent, rule) for trial in result.trials]
    if result.incumbent is not None:
        lines.append(f"incumbent {result.incumbent['path']}: {result.incumbent['mean_m']:.0f} m, "
                     f"{result.incumbent['tracks_lapped']}/{result.incumbent['tracks']} lapped on the fresh set")
    lines.append(f"winner: {result.winner}" if result.winner is not None else
                 "no winner: no finalist qualified" if rule.qualify is not None else "no winner: no kept checkpoint")
    return "\n".join(lines)
