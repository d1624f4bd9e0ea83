"""``--ray auto|ADDRESS``: evaluation episodes, collection shards and sweep trials on a Ray cluster.

Ray is optional (the ``ray`` extra): nothing imports it until a command is given ``--ray``, and
without the flag the commands run their local process pools as before. Ray stands in for the pool
one for one: each worker is an actor that builds its state once (the driver and its envs, or the
teacher), as a pool worker's initializer does, and takes one CPU; a task goes to whichever actor
is free, and each result comes back with its task's index, so a command keeps task order and
its results are the local pool's for the same seeds. An actor whose process dies is restarted
(its state built again) and the task it was running is run again, so a killed worker loses that
one task and the results do not change.
"""

from __future__ import annotations

import importlib.util
import json
import os
import socket
from typing import Callable, Iterator, Sequence

from racing.errors import RacingError

EXTRA_HINT = 'pip install -e ".[ray]"'
RUNTIME_ENV_VAR = "RACING_RAY_RUNTIME_ENV"
"""A JSON Ray runtime env for ``--ray ADDRESS`` (e.g. a ``working_dir`` that ships this checkout)."""

RESTARTS = 3
"""How often one actor is restarted, and one task run again, before the run fails: a worker that
keeps dying is a bug, not bad luck."""


class RayError(RacingError, RuntimeError):
    """``--ray`` cannot be served: Ray is not installed, the address does not answer, or the
    runtime env is not valid."""


_connected: str | None = None  # the --ray value this process is connected with


_MISSING = f"--ray: Ray is not installed; install the ray extra: {EXTRA_HINT}"


def check_installed() -> None:
    """Fail before any work if Ray is missing, without importing it (:func:`connect` must set the
    node's address first)."""
    if importlib.util.find_spec("ray") is None:
        raise RayError(_MISSING)


def import_ray():
    """The ``ray`` module, or a :class:`RayError` that names the extra to install."""
    try:
        import ray
    except ImportError:
        raise RayError(_MISSING) from None
    return ray


def _runtime_env() -> dict | None:
    text = os.environ.get(RUNTIME_ENV_VAR)
    if not text:
        return None
    try:
        runtime_env = json.loads(text)
    except json.JSONDecodeError as err:
        raise RayError(f"{RUNTIME_ENV_VAR}: not valid JSON: {err}") from None
    if not isinstance(runtime_env, dict):
        raise RayError(f"{RUNTIME_ENV_VAR}: must be a JSON object (a Ray runtime env), not {text!r}")
    return runtime_env


def _check_reachable(address: str) -> None:
    """Fail in seconds at a ``HOST:PORT`` where nothing listens, where ``ray.init`` would retry
    for many minutes."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise RayError(f"--ray {address}: give auto, HOST:PORT of a Ray head node or ray://HOST:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=10).close()
    except OSError as err:
        raise RayError(f"--ray {address}: no Ray cluster answers there ({err.strerror or err})") from None


def connect(address: str) -> None:
    """Join the Ray cluster at ``address``, or with ``auto`` the one in ``RAY_ADDRESS`` (as in a
    ``ray job submit`` job) or else a new local instance of this machine's cores, on loopback only.

    Once per process: a second call with the same value reuses the connection (so
    ``select-agent`` starts one instance for all its checkpoints)."""
    global _connected
    if _connected is not None:
        if address != _connected:
            raise RayError(f"--ray {address}: this process is already connected with --ray {_connected}")
        return
    target = os.environ.get("RAY_ADDRESS") if address == "auto" else address
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage report leaves the machine
    if not target:
        # Ray's switch for the platforms it runs single-node on: the node takes the loopback
        # address, so a local instance listens on 127.0.0.1 and nowhere else (read at import)
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    if target and "://" not in target:
        _check_reachable(target)
    ray = import_ray()
    if not ray.is_initialized():
        options = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR")
        try:
            if target:
                ray.init(address=target, runtime_env=_runtime_env(), **options)
            else:
                ray.init(address="local", num_cpus=os.cpu_count() or 1, **options)
        except (ConnectionError, ValueError, RuntimeError) as err:
            raise RayError(f"--ray {address}: cannot connect to a Ray cluster there: "
                           f"{str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__}") from None
        if not target and not ray.util.get_node_ip_address().startswith("127."):
            ray.shutdown()
            raise RayError(f"--ray {address}: the local instance would listen beyond loopback (Ray was imported "
                           "before racing.distributed.connect could set it up); nothing was started")
    _connected = address


def cluster_cpus() -> int:
    """The CPUs of the connected cluster: how many one-CPU actors run at once."""
    return max(1, int(import_ray().cluster_resources().get("CPU", 1)))


class _Host:
    """A Ray actor around one pool worker: ``state = make_state(*args)`` once, then ``state(task)``."""

    def __init__(self, make_state: Callable, args: tuple) -> None:
        import torch

        torch.set_num_threads(1)  # one CPU per actor, as each pool worker has one thread
        self.state = make_state(*args)

    def run(self, task):
        return self.state(task)


def on_actors(address: str, make_state: Callable, args: tuple, tasks: Sequence,
              workers: int | None = None) -> Iterator[tuple[int, object]]:
    """``(k, make_state(*args)(tasks[k]))`` for every task, as they finish, from up to ``workers``
    one-CPU actors on the cluster at ``address`` (its CPUs by default); see :func:`connect`."""
    connect(address)
    ray = import_ray()
    if not tasks:
        return
    host = ray.remote(num_cpus=1, max_restarts=RESTARTS, max_task_retries=RESTARTS)(_Host)
    actors = [host.remote(make_state, args) for _ in range(min(workers or cluster_cpus(), len(tasks)))]
    queue = iter(range(len(tasks)))
    pending: dict = {}  # object ref -> (task index, the actor running it)

    def submit(actor) -> None:
        k = next(queue, None)
        if k is not None:
            pending[actor.run.remote(tasks[k])] = (k, actor)

    try:
        for actor in actors:
            submit(actor)
        while pending:
            (done,), _ = ray.wait(list(pending), num_returns=1)
            k, actor = pending.pop(done)
            try:
                result = ray.get(done)
            except ray.exceptions.RayActorError as err:
                raise RayError(f"a Ray worker was lost for good (each is restarted {RESTARTS} times): "
                               f"{str(err).strip().splitlines()[0]}") from None
            submit(actor)
            yield k, result
    finally:
        for actor in actors:  # their processes end, and their envs with them
            ray.kill(actor)
