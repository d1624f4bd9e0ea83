"""The drivers by name: one table from a driver's name to how it is built and which options it reads.

``racing evaluate --driver``, ``telemetry``, ``select-agent``, ``sweep`` and ``bench-pixels`` all
build their drivers here, so a name means one thing everywhere. It lives in ``racing.coupling``
because only coupling sees both the agents and perception.

- ``sonar``: a sonar agent on the true rays (the shipped one; ``--agent`` a racing checkpoint or
  any stable-baselines3 PPO/A2C zip, whose env ``--env-config`` gives).
- ``pixels``: the shipped pixel pipeline, the pixel-pipeline agent on the Oracle's rays from the
  shipped segmenter's map. ``--perception`` takes any perception checkpoint: a segmenter drives
  through the Oracle, a ray CNN through its regressed rays, each with its default agent.
- ``ray-cnn``: the shipped ray CNN (SonarNet) of a loss weighting (``--weighting``, gradient by
  default) with the agent it was trained for.
- ``coupled``: the shipped coupled pair, agent and ray CNN retrained together.
- ``oracle-truth``: the Oracle on the true segmentation, a diagnostic (no segmenter, not a pixel driver).

A factory is a :func:`functools.partial` of paths, so it pickles for the evaluation's workers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from functools import partial
from pathlib import Path

from racing.agents.sb3_zip import load_agent
from racing.agents.sweep import TRUE_SONAR, SweepDriving
from racing.coupling.oracle_driver import TRUTH_CONFIG, OracleDriver
from racing.coupling.oracle_training import ORACLE_TRAINING, PIXEL_TRAINING
from racing.coupling.pixel_driver import PixelDriver, load_pixel_driver
from racing.envs.track_env import TrackEnvConfig
from racing.errors import RacingError
from racing.evaluation.rollout import Driver
from racing.perception.common.weighting import WEIGHTINGS
from racing.shipped import (COUPLED_DIR, DEFAULT_RAY_CNN_WEIGHTING, PIXEL_PIPELINE_AGENT, RAY_CNN_AGENT, SEGMENTER,
                            SONAR_AGENT, checkpoint_in, ray_cnn)


class DriverError(RacingError):
    """Drivers or driver options that do not fit together; the message names the option."""


@dataclass(frozen=True)
class DriverOptions:
    """What a command says about its drivers; each driver reads the options its table row names."""

    agent: Path | None = None  # --agent
    perception: Path | None = None  # --perception
    weightings: tuple[str, ...] = ()  # --weighting
    env_config: TrackEnvConfig | None = None  # --env-config
    ray_cast: str | None = None  # --ray-cast

    def given(self) -> list[str]:
        return [f.name for f in fields(self) if getattr(self, f.name) not in (None, ())]


FLAGS = {"agent": "--agent", "perception": "--perception", "weightings": "--weighting", "env_config": "--env-config",
         "ray_cast": "--ray-cast"}


@dataclass(frozen=True)
class DriverKind:
    name: str
    help: str  # what drives, for the commands' help and bench-pixels' JSON
    reads: tuple[str, ...]  # the DriverOptions fields it takes
    build: Callable[[DriverOptions], dict[str, partial]]  # options → label → factory


def _sonar(o: DriverOptions) -> dict[str, partial]:
    return {"sonar": partial(load_agent, checkpoint_in(o.agent or SONAR_AGENT, "agent.zip"), o.env_config)}


def _ray_cast(o: DriverOptions) -> dict:
    """The keyword a ``--ray-cast`` adds (none without it, so the factory stays the default's)."""
    return {} if o.ray_cast is None else {"ray_cast": o.ray_cast}


def _pixels(o: DriverOptions) -> dict[str, partial]:
    agent = None if o.agent is None else checkpoint_in(o.agent, "agent.zip")
    return {"pixels": partial(load_pixel_driver, agent, checkpoint_in(o.perception or SEGMENTER,
                                                                      "perception.safetensors"), **_ray_cast(o))}


def _ray_cnn(o: DriverOptions) -> dict[str, partial]:
    """One row per weighting; labelled ``ray-cnn:W`` where the weighting was asked for."""
    agent = checkpoint_in(o.agent or RAY_CNN_AGENT, "agent.zip")
    return {("ray-cnn" if not o.weightings else f"ray-cnn:{w}"): partial(PixelDriver.load, agent, ray_cnn(w))
            for w in o.weightings or (DEFAULT_RAY_CNN_WEIGHTING,)}


def _coupled(o: DriverOptions) -> dict[str, partial]:
    return {"coupled": partial(PixelDriver.load, COUPLED_DIR / "agent.zip", COUPLED_DIR / "perception.safetensors")}


def _oracle_truth(o: DriverOptions) -> dict[str, partial]:
    config = {} if o.ray_cast is None else {"config": replace(TRUTH_CONFIG, ray_cast=o.ray_cast)}
    return {"oracle-truth": partial(OracleDriver.load, checkpoint_in(o.agent or PIXEL_PIPELINE_AGENT, "agent.zip"),
                                    None, **config)}


DRIVERS = {kind.name: kind for kind in (
    DriverKind("sonar", "the sonar agent on the true rays", ("agent", "env_config"), _sonar),
    DriverKind("pixels", "the shipped pixel pipeline: the segmenter, the Oracle's rays on its map, the "
               "pixel-pipeline agent (or any perception checkpoint with its default agent)",
               ("agent", "perception", "ray_cast"), _pixels),
    DriverKind("ray-cnn", "a shipped ray CNN (SonarNet) of a loss weighting and the agent it was trained for",
               ("agent", "weightings"), _ray_cnn),
    DriverKind("coupled", "the shipped coupled pair (agent and ray CNN retrained together)", (), _coupled),
    DriverKind("oracle-truth", "the Oracle on the true segmentation (a diagnostic: no segmenter)",
               ("agent", "ray_cast"), _oracle_truth),
)}


def parse_weightings(spec: str | None) -> tuple[str, ...]:
    """``--weighting``: comma-separated weightings, or ``all``."""
    if spec is None:
        return ()
    if spec == "all":
        return WEIGHTINGS
    return tuple(_known_names(spec, WEIGHTINGS, "--weighting", "weighting", " or all"))


def parse_drivers(spec: str) -> list[str]:
    return _known_names(spec, DRIVERS, "--driver", "driver")


def _known_names(spec: str, known, option: str, what: str, more: str = "") -> list[str]:
    """The comma-separated names of ``spec``, each once, in order; a :class:`DriverError` names any not ``known``."""
    names = list(dict.fromkeys(name.strip() for name in spec.split(",") if name.strip()))
    unknown = [name for name in names if name not in known]
    if unknown or not names:
        raise DriverError(f"{option}: unknown {what} {', '.join(map(repr, unknown)) or repr(spec)}; choose from "
                          f"{', '.join(known)}{more}")
    return names


def driver_factories(spec: str, options: DriverOptions = DriverOptions()) -> dict[str, partial]:
    """Label → factory for each driver of ``--driver`` (a ray-cnn row per weighting); an option
    that none of them reads is refused, so it cannot be silently ignored."""
    names = parse_drivers(spec)
    for option in options.given():
        if not any(option in DRIVERS[name].reads for name in names):
            readers = [kind.name for kind in DRIVERS.values() if option in kind.reads]
            raise DriverError(f"{FLAGS[option]}: none of the drivers {', '.join(names)} reads it "
                              f"(it is for {', '.join(readers)})")
    return {label: factory for name in names for label, factory in DRIVERS[name].build(options).items()}


def loaded_paths(factory: partial) -> list[str]:
    """The checkpoints a factory loads, for the records (``evaluate --json``'s ``loaded``)."""
    return [str(a) for a in factory.args if isinstance(a, (str, Path))]


def driver_from_spec(spec: str, options: DriverOptions = DriverOptions()) -> tuple[str, Driver]:
    """One side of ``telemetry compare``: a driver's name (``ray-cnn:WEIGHTING`` for one
    weighting), an agent zip, or a perception checkpoint or model folder (driven as ``pixels``),
    built with the options its kind reads."""
    path = Path(spec)
    if spec.endswith(".zip"):
        return spec, load_agent(path, options.env_config)
    if spec.endswith(".safetensors") or path.is_dir():
        return spec, load_pixel_driver(options.agent, checkpoint_in(path, "perception.safetensors"))
    name, _, weighting = spec.partition(":")
    if weighting and name != "ray-cnn":
        raise DriverError(f"{spec}: only ray-cnn takes a :WEIGHTING")
    wanted = replace(options, weightings=parse_weightings(weighting) if weighting else options.weightings)
    label, factory = one_driver(parse_drivers(name)[0], wanted)
    return label, factory()


def one_driver(name: str, options: DriverOptions = DriverOptions()) -> tuple[str, partial]:
    """The label and factory of driver ``name`` built with the options it reads (the others
    left out); one driver only (one weighting for ray-cnn)."""
    kind = DRIVERS[name]
    (label, factory), *more = kind.build(DriverOptions(**{f: getattr(options, f) for f in kind.reads})).items()
    if more:
        raise DriverError(f"--weighting: {name} is driven here once; give one weighting, not {len(more) + 1}")
    return label, factory


def checkpoint_driver(kind: str, path: str | Path) -> Driver:
    """The driver ``kind`` with the agent checkpoint at ``path``: how a sweep or select-agent
    drives each checkpoint it scores (``partial(checkpoint_driver, kind)`` pickles)."""
    return one_driver(kind, DriverOptions(agent=Path(path)))[1]()


ORACLE_SOURCE = SweepDriving("oracle", ORACLE_TRAINING, partial(checkpoint_driver, "pixels"))
"""``--sonar-source oracle``: trained on the Oracle's rays on the true segmentation, each
checkpoint scored driving as ``pixels``."""
PIXELS_SOURCE = SweepDriving("pixels", PIXEL_TRAINING, partial(checkpoint_driver, "pixels"))
"""``--sonar-source pixels``: trained on the rays ``--driver pixels`` drives on (the Oracle on the
shipped segmenter's map), each checkpoint scored driving as ``pixels``."""

SONAR_SOURCES: dict[str, SweepDriving] = {source.name: source for source in (TRUE_SONAR, ORACLE_SOURCE, PIXELS_SOURCE)}
"""``--sonar-source`` of train-agent, select-agent, sweep and bench --train: what the agent's rays
are while it trains (``envs``) and while its checkpoints are scored (``make_driver``)."""


def sonar_source(name: str) -> SweepDriving:
    if name not in SONAR_SOURCES:
        raise DriverError(f"--sonar-source: {name!r} is not {', '.join(list(SONAR_SOURCES)[:-1])} or "
                          f"{list(SONAR_SOURCES)[-1]}")
    return SONAR_SOURCES[name]
