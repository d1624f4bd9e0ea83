"""``racing train-perception --config FILE``: a training recipe, and the command's options laid over it.

A recipe is a TOML file with one table: ``[sonarnet]`` holds
:class:`~racing.perception.sonarnet.train.PerceptionTrainConfig` keys (the ray CNN), ``[segnet]``
:class:`~racing.perception.segmentation.train.SegmenterTrainConfig` keys (the segmenter, its
``task`` segmentation, joint or oracle-rays), with their nested tables (``[segnet.learned]``, ``[segnet.model]``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from racing.configuration import ConfigError, load_config, read_toml
from racing.perception.segmentation.train import SegmenterTrainConfig
from racing.perception.sonarnet.train import PerceptionTrainConfig

TABLES = {"sonarnet": PerceptionTrainConfig, "segnet": SegmenterTrainConfig}
TASK_TABLES = {"rays": "sonarnet", "segmentation": "segnet", "joint": "segnet", "oracle-rays": "segnet"}  # train-perception's --task


def training_config(path: str | Path | None = None, task: str | None = None,
                    overrides: Mapping[str, Any] | None = None) -> PerceptionTrainConfig | SegmenterTrainConfig:
    """The config of the recipe at ``path`` (or of ``task``'s defaults without one: rays by
    default) with ``overrides`` laid over it; ``task`` must be one the recipe trains. An error
    names the file and key path, or the key path of an override."""
    if task is not None and task not in TASK_TABLES:
        raise ConfigError("task", f"must be one of {', '.join(TASK_TABLES)}, not {task!r}")
    table = TASK_TABLES[task or "rays"]
    if path is not None:
        tables = list(read_toml(path))
        if len(tables) != 1 or tables[0] not in TABLES:
            raise ConfigError(str(path), f"a training recipe holds one table, [sonarnet] or [segnet], not {tables}")
        if task is not None and TASK_TABLES[task] != tables[0]:
            raise ConfigError("task", f"{task} trains a {table} model, and {path} is a [{tables[0]}] recipe")
        table = tables[0]
    segmenter_task = {"task": task} if table == "segnet" and task is not None else {}
    return load_config(TABLES[table], path, {**segmenter_task, **(overrides or {})}, table=table)
