"""A vector env for a few cores: the envs step in groups, one group in this process and each other
in a worker process of its own, side by side.

stable-baselines3's ``SubprocVecEnv`` gives every env a process: eight sonar envs, each stepping
in about 0.1 ms, then pay more in pipes and wake-ups than they step, and lost to ``DummyVecEnv``
on 2 cores. Here each process steps a ``DummyVecEnv`` of its group, so a step costs one message
per worker, not per env; observations, rewards and dones come back through shared memory and only
the info dicts through the pipe. While the workers step their groups, this process steps its own.

Each env sees exactly the calls it would see in one ``DummyVecEnv`` of all of them (the same
seeds, the same resets at episode ends), so a run gives the same numbers, bit for bit, as
``DummyVecEnv`` over the same env factories. It is a standard ``VecEnv``: any stable-baselines3
learner, ``VecNormalize`` or RL Zoo takes it.

``wrap_group`` wraps each group's ``DummyVecEnv`` where it steps (a ``VecEnvWrapper``, built in
the group's process): work that is cheaper over a batch, such as a segmenter over every env's
frame, then runs once a step per process, on that process's core.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.shared_memory import SharedMemory

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper, VecEnv, VecEnvIndices

from racing.errors import RacingError

GroupWrapper = Callable[[VecEnv], VecEnv]
"""A group's ``DummyVecEnv`` → the vec env that steps it (picklable: it is sent to the worker)."""


class _Buffers:
    """The step's arrays of one group, in shared memory: actions in, observations, rewards and dones out."""

    def __init__(self, n_envs: int, observation_space: gym.spaces.Box, action_space: gym.spaces.Box,
                 names: dict[str, str] | None = None) -> None:
        layout = {"actions": ((n_envs, *action_space.shape), action_space.dtype),
                  "observations": ((n_envs, *observation_space.shape), observation_space.dtype),
                  "rewards": ((n_envs,), np.float32),  # DummyVecEnv's dtypes, so the numbers match
                  "dones": ((n_envs,), np.bool_)}
        self.memory = {}
        self.arrays = {}
        for key, (shape, dtype) in layout.items():
            size = max(1, int(np.prod(shape)) * np.dtype(dtype).itemsize)
            memory = SharedMemory(create=names is None, size=size, name=None if names is None else names[key])
            self.memory[key] = memory
            self.arrays[key] = np.ndarray(shape, dtype=dtype, buffer=memory.buf)

    def names(self) -> dict[str, str]:
        return {key: memory.name for key, memory in self.memory.items()}

    def close(self, unlink: bool) -> None:
        self.arrays = {}
        for memory in self.memory.values():
            memory.close()
            if unlink:
                memory.unlink()


def _group(env_fns: Sequence[Callable[[], gym.Env]], wrap_group: GroupWrapper | None) -> tuple[DummyVecEnv, VecEnv]:
    """A group's ``DummyVecEnv`` (which holds the envs' seeds and reset infos) and the vec env that steps it."""
    envs = DummyVecEnv(list(env_fns))
    return envs, envs if wrap_group is None else wrap_group(envs)


def _worker(remote, parent_remote, payload: CloudpickleWrapper, names: dict[str, str]) -> None:
    parent_remote.close()
    try:
        base, envs = _group(*payload.var)
    except Exception as err:  # an env that cannot be built: the main process raises it (exceptions may not pickle)
        remote.send((isinstance(err, RacingError), str(err) if isinstance(err, RacingError) else traceback.format_exc()))
        remote.close()
        return
    remote.send(None)
    buffers = _Buffers(envs.num_envs, envs.observation_space, envs.action_space, names)
    try:
        while True:
            command, data = remote.recv()
            if command == "step":
                observations, rewards, dones, infos = envs.step(buffers.arrays["actions"].copy())
                buffers.arrays["observations"][:] = observations
                buffers.arrays["rewards"][:] = rewards
                buffers.arrays["dones"][:] = dones
                remote.send(infos)
            elif command == "reset":
                base._seeds, base._options = data
                buffers.arrays["observations"][:] = envs.reset()
                remote.send(base.reset_infos)
            elif command == "call":
                name, args, kwargs, indices = data
                remote.send(envs.env_method(name, *args, indices=indices, **kwargs))
            elif command == "get_attr":
                name, indices = data
                remote.send(envs.get_attr(name, indices))
            elif command == "set_attr":
                name, value, indices = data
                envs.set_attr(name, value, indices)
                remote.send([None] * len(indices))
            elif command == "is_wrapped":
                wrapper_class, indices = data
                remote.send(envs.env_is_wrapped(wrapper_class, indices))
            elif command == "close":
                envs.close()
                remote.send(None)
                break
    except (KeyboardInterrupt, EOFError):
        pass
    finally:
        buffers.close(unlink=False)
        remote.close()


class _Worker:
    """The main process's end of one worker: its pipe, its process and its group's buffers."""

    def __init__(self, ctx, env_fns: Sequence[Callable[[], gym.Env]], wrap_group: GroupWrapper | None,
                 observation_space, action_space) -> None:
        self.n_envs = len(env_fns)
        self.buffers = _Buffers(self.n_envs, observation_space, action_space)
        self.remote, work_remote = ctx.Pipe()
        # daemon: a crashed main process leaves no worker behind
        self.process = ctx.Process(target=_worker, daemon=True,
                                   args=(work_remote, self.remote, CloudpickleWrapper((list(env_fns), wrap_group)),
                                         self.buffers.names()))
        self.process.start()
        work_remote.close()
        failed = self.remote.recv()
        if failed is not None:
            self.process.join()
            self.buffers.close(unlink=True)
            users, message = failed
            if users:
                raise RacingError(message)  # one line, as the env would have raised it in this process
            raise RuntimeError(f"an env worker could not build its envs:\n{message}")

    def ask(self, command: str, data=None):
        self.remote.send((command, data))
        return self.remote.recv()


class GroupedVecEnv(VecEnv):
    """``n_processes`` groups of envs, contiguous in index, stepped side by side: the first group
    in this process, each other in a worker process. With ``n_processes=1`` it is a
    ``DummyVecEnv`` (wrapped by ``wrap_group``, if given). Box observation and action spaces
    only (the wrapped group's spaces, where ``wrap_group`` is given)."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], n_processes: int = 2,
                 start_method: str = "forkserver", wrap_group: GroupWrapper | None = None) -> None:
        if not 1 <= n_processes <= len(env_fns):
            raise ValueError(f"n_processes must be between 1 and the {len(env_fns)} envs, not {n_processes}")
        bounds = np.linspace(0, len(env_fns), n_processes + 1).round().astype(int)
        self._slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        self._local_base, self._local = _group(env_fns[self._slices[0]], wrap_group)
        space_error = [name for name, space in (("observation", self._local.observation_space),
                                                ("action", self._local.action_space))
                       if not isinstance(space, gym.spaces.Box)]
        if space_error:
            raise ValueError(f"GroupedVecEnv takes Box spaces only, not the {space_error[0]} space "
                             f"{getattr(self._local, space_error[0] + '_space')}")
        ctx = mp.get_context(start_method)
        self._workers = [_Worker(ctx, env_fns[part], wrap_group, self._local.observation_space,
                                 self._local.action_space)
                         for part in self._slices[1:]]
        super().__init__(len(env_fns), self._local.observation_space, self._local.action_space)
        self._actions = None
        self.closed = False

    def worker_pids(self) -> list[int]:
        """The worker processes' ids (the first group steps in this process)."""
        return [worker.process.pid for worker in self._workers]

    # --- stepping -------------------------------------------------------------------------
    def reset(self):
        local = self._slices[0]
        self._local_base._seeds, self._local_base._options = self._seeds[local], self._options[local]
        for worker, part in zip(self._workers, self._slices[1:]):
            worker.remote.send(("reset", (self._seeds[part], self._options[part])))
        observations = [self._local.reset()]
        self.reset_infos = list(self._local_base.reset_infos)
        for worker in self._workers:
            self.reset_infos += worker.remote.recv()
            observations.append(worker.buffers.arrays["observations"].copy())
        self._reset_seeds()
        self._reset_options()
        return np.concatenate(observations)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)
        for worker, part in zip(self._workers, self._slices[1:]):
            worker.buffers.arrays["actions"][:] = self._actions[part]
            worker.remote.send(("step", None))

    def step_wait(self):
        observations, rewards, dones, infos = self._local.step(self._actions[self._slices[0]])
        observations, rewards, dones, infos = [observations], [rewards], [dones], list(infos)
        for worker in self._workers:
            infos += worker.remote.recv()
            arrays = worker.buffers.arrays
            observations.append(arrays["observations"].copy())
            rewards.append(arrays["rewards"].copy())
            dones.append(arrays["dones"].copy())
        return np.concatenate(observations), np.concatenate(rewards), np.concatenate(dones), infos

    def close(self) -> None:
        if self.closed:
            return
        for worker in self._workers:
            if worker.process.is_alive():
                worker.ask("close")
            worker.process.join()
            worker.buffers.close(unlink=True)
        self._local.close()
        self.closed = True

    # --- the VecEnv methods that reach individual envs ----------------------------------------
    def _by_group(self, indices: VecEnvIndices):
        """(group, that group's own indices, positions in the answer) for each group ``indices`` touch."""
        wanted = list(self._get_indices(indices))
        for group, part in enumerate(self._slices):
            mine = [(position, i - part.start) for position, i in enumerate(wanted) if part.start <= i < part.stop]
            if mine:
                yield group, [i for _, i in mine], [position for position, _ in mine]

    def _gather(self, indices: VecEnvIndices, local_call, command: str, make_data):
        answer = [None] * len(list(self._get_indices(indices)))
        for group, own, positions in self._by_group(indices):
            values = local_call(own) if group == 0 else self._workers[group - 1].ask(command, make_data(own))
            for position, value in zip(positions, values):
                answer[position] = value
        return answer

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list:
        return self._gather(indices, lambda own: self._local.get_attr(attr_name, own), "get_attr",
                            lambda own: (attr_name, own))

    def set_attr(self, attr_name: str, value, indices: VecEnvIndices = None) -> None:
        self._gather(indices, lambda own: [self._local.set_attr(attr_name, value, own)] * len(own), "set_attr",
                     lambda own: (attr_name, value, own))  # each group answers a None per env

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list:
        return self._gather(indices, lambda own: self._local.env_method(method_name, *method_args, indices=own,
                                                                        **method_kwargs),
                            "call", lambda own: (method_name, method_args, method_kwargs, own))

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return self._gather(indices, lambda own: self._local.env_is_wrapped(wrapper_class, own), "is_wrapped",
                            lambda own: (wrapper_class, own))

    def get_images(self) -> list:
        return self.env_method("render")
