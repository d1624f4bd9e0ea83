"""``racing bench-pixels``: the CNN's inference time and memory, and the pixel pipeline's env steps/s;
with ``--json``, every module of the pixel and Oracle paths timed and its peak memory taken alone
(after the Oracle report's section 5.3)."""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

import numpy as np
import torch
from gymnasium.wrappers import TimeLimit

from racing.timing import ForwardBench, Timed, bench_forward
from racing.coupling.pixel_driver import PixelDriver
from racing.envs.track_env import TrackEnv
from racing.perception.common.encoder import fused_for_inference


def bench_inference(driver: PixelDriver, batch: int, repeats: int, seed: int = 0) -> ForwardBench:
    """The ray CNN's forward pass, timed by :func:`racing.timing.bench_forward`."""
    return bench_forward(driver.model.eval(), batch, repeats, seed)


@dataclass(frozen=True)
class PipelineResult:
    steps: int
    resets: int
    steps_per_s: float
    real_time_factor: float
    per_step_ms: dict[str, float]  # see PER_STEP_MS


PER_STEP_MS = {"camera": "the camera's render", "perception": "the perception wrapper's step: the ray CNN, or "
               "the segmenter and the Oracle", "segmenter": "of perception, the Oracle drivers' map: the segmenter "
               "graph with the reduce and smoothing (the true segmentation's lookup for oracle-truth)",
               "oracle": "of perception, the Oracle's rays on that map: the table cast and the memory",
               "agent": "the agent's action", "rest": "physics, sonar, frame stacking and wrappers"}


def bench_pipeline(driver, track: str, steps: int, seed: int = 0) -> PipelineResult:
    """Drive ``steps`` env steps from pixels (600-step episodes), timing the camera, the perception
    wrapper's step (the CNN, or the segmenter and the Oracle, each also on its own) and the agent
    (:data:`PER_STEP_MS`)."""
    wrapped = driver.wrap_env(TrackEnv(track, observation="both", config=driver.env_config))
    env = TimeLimit(wrapped, 600)
    base = env.unwrapped
    totals = {"camera": 0.0, "perception": 0.0, "agent": 0.0}
    observation, info = env.reset(seed=seed)
    base._camera.capture = Timed(base._camera.capture, totals, "camera")
    wrapped._perceive = Timed(wrapped._perceive, totals, "perception")
    parts = {}
    if hasattr(wrapped, "oracle"):  # an Oracle driver: its map and its rays, inside the perception step
        parts = {"segmenter": 0.0, "oracle": 0.0}
        wrapped.score_map = Timed(wrapped.score_map, parts, "segmenter")
        wrapped.oracle.rays = Timed(wrapped.oracle.rays, parts, "oracle")
    act = Timed(driver.act, totals, "agent")
    resets = 1
    start = time.perf_counter()
    for _ in range(steps):
        observation, _, terminated, truncated, info = env.step(act(observation, info))
        if terminated or truncated:
            observation, info = env.reset()
            resets += 1
    total = time.perf_counter() - start
    env.close()
    per_step = {k: v / steps * 1e3 for k, v in totals.items()}
    per_step["rest"] = total / steps * 1e3 - sum(per_step.values())
    per_step.update({k: v / steps * 1e3 for k, v in parts.items()})
    rate = steps / total
    return PipelineResult(steps, resets, rate, rate / driver.env_config.control_hz, per_step)


MODULES = ("camera", "segmenter_eager", "segmenter", "drivability", "reduce", "smoothing", "rays", "soft_rays",
           "memory", "sonarnet", "agent")
MODULES_ARE = {"segmenter_eager": "the segmenter's probabilities in eager torch (batch norms folded), as it "
               "drove before the fused graph", "segmenter": "the segmenter's probabilities as one ONNX Runtime graph",
               "drivability": "frames to the Oracle's smoothed drivability map in one ONNX Runtime graph (the "
               "segmenter, reduce and smoothing: what the shipped driver runs)",
               "reduce": "the torch reduce, the differentiable reference", "smoothing": "the torch smoothing, likewise",
               "rays": "the hard cast: the precomputed pixel table's gather and the first crossing",
               "soft_rays": "the soft (differentiable) cast in torch, smoothing folded into its table",
               "memory": "the bird's-eye memory: carry, observe and cast"}
BATCHES = (1, 64)


def _module_runner(name: str, setup: dict):
    """A function running module ``name`` on a batch of b frames; builds only what that module needs."""
    from racing.perception.oracle.rays import OracleConfig

    rng = np.random.default_rng(0)
    config = OracleConfig()
    frames = lambda: torch.from_numpy(rng.integers(0, 256, (64, 3, 64, 64), dtype=np.uint8))  # noqa: E731
    probabilities = lambda: torch.softmax(torch.from_numpy(rng.normal(0, 3, (64, 6, 64, 64)).astype(np.float32)), 1)  # noqa: E731
    if name == "camera":
        env = TrackEnv(setup["track"], observation="camera", config=setup["env_config"])
        env.reset(seed=0)
        camera, xy, heading = env.unwrapped._camera, env.unwrapped.track.xy_m, env.unwrapped.track.tangent
        poses = [(float(xy[k, 0]), float(xy[k, 1]), float(np.arctan2(heading[k, 1], heading[k, 0])))
                 for k in range(0, len(xy), 4)]  # along the lap, so the visible chunks change as they do driving
        turn = iter(range(10**9))
        return lambda b: [camera.capture(*poses[next(turn) % len(poses)]) for _ in range(b)]
    if name in ("segmenter_eager", "segmenter", "drivability"):
        from racing.perception.oracle.runtime import with_drivability
        from racing.perception.segmentation.model import load_segmenter
        from racing.perception.segmentation.runtime import GraphRuntime, segnet_graph

        model, x = load_segmenter(setup["segmenter"])[0], frames()
        if name == "segmenter_eager":
            fused = fused_for_inference(model)
            return lambda b: torch.softmax(fused(x[:b]).logits, 1)
        graph = segnet_graph(model)
        runtime, x = GraphRuntime(with_drivability(graph, config) if name == "drivability" else graph), x.numpy()
        return lambda b: runtime(x[:b])
    if name == "reduce":
        from racing.perception.oracle.scores import reduce

        p = probabilities()
        return lambda b: reduce(p[:b], config.mode, config.t, config.scores)
    from racing.perception.oracle.rays import score_maps

    if name in ("smoothing", "rays", "soft_rays", "memory"):
        maps = score_maps(probabilities(), config)
    if name == "smoothing":
        from racing.perception.oracle.scores import gaussian_kernel, smooth

        kernel = gaussian_kernel(5, 1.0)
        return lambda b: smooth(maps[:b], kernel, padding="replicate")
    if name == "rays":
        from racing.perception.oracle.ipm import RayCaster

        caster = RayCaster(setup["camera"], setup["angles"])
        maps = maps.numpy()  # as the driver's graph gives them
        return lambda b: caster.cast(maps[:b])
    if name == "soft_rays":
        from racing.perception.oracle.ipm import RayCaster
        from racing.perception.oracle.scores import reduce

        caster = RayCaster(setup["camera"], setup["angles"], kernel=config.kernel())
        unsmoothed = reduce(probabilities(), "weighted", config.t, config.scores)  # the differentiable mode
        return lambda b: caster.soft_cast(unsmoothed[:b])
    if name == "memory":
        from racing.perception.oracle.ipm import GroundMemory

        memories = [GroundMemory(setup["camera"], setup["angles"]) for _ in range(64)]
        maps = maps.numpy()

        def step(b):
            for memory, m in zip(memories[:b], maps[:b]):
                memory.carry(20.0, 0.5, 0.1, 0.05)
                memory.observe(m)
                memory.cast()
        return step
    if name == "sonarnet":
        from racing.perception.common.checkpoint import load_perception

        model, x = fused_for_inference(load_perception(setup["sonarnet"])[0]), frames()  # as it drives
        return lambda b: model(x[:b])
    if name == "agent":
        from racing.agents.policy import SonarAgent

        agent = SonarAgent.load(setup["agent"])
        observations = rng.uniform(0, 1, (64, agent.policy.observation_space.shape[0])).astype(np.float32)
        return lambda b: agent.actions(observations[:b])
    raise ValueError(f"unknown module {name!r}")


def _status_mb(field: str) -> float:
    """``VmRSS`` (resident now) or ``VmHWM`` (its peak) of this process from /proc, in MB. Unlike
    ``ru_maxrss``, which Linux carries over an exec, a fresh process's peak is its own."""
    with open("/proc/self/status", encoding="ascii") as status:
        for line in status:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    raise OSError(f"/proc/self/status has no {field}")


def _module_worker(name: str, setup: dict, repeats: int, queue) -> None:
    torch.set_num_threads(1)
    result = {"base_mb": _status_mb("VmRSS")}
    with torch.no_grad():
        run = _module_runner(name, setup)
        for b in BATCHES:
            for _ in range(3):  # warm up: allocator and kernels
                run(b)
            times = []
            for _ in range(max(3, repeats // b)):
                start = time.perf_counter()
                run(b)
                times.append(time.perf_counter() - start)
            result[f"ms_batch{b}"] = statistics.median(times) * 1e3 / b
    result["peak_mb"] = _status_mb("VmHWM")
    queue.put(result)


def module_setup(agent_path, segmenter_path, sonarnet_path, track: str) -> dict:
    """What :func:`module_bench` needs: the pixel pipeline agent's camera, rays and env, and the paths."""
    from racing.agents.policy import SonarAgent
    from racing.sim.sensors import ray_angles

    env_config = SonarAgent.load(agent_path).env_config
    return {"agent": str(agent_path), "segmenter": str(segmenter_path) if segmenter_path else None,
            "sonarnet": str(sonarnet_path), "track": track, "env_config": env_config, "camera": env_config.camera,
            "angles": ray_angles(env_config.ray_angles)}


def module_bench(name: str, setup: dict, repeats: int = 200) -> dict:
    """One module's ms per frame at batch 1 and 64 (the median over about ``repeats`` frames of
    repeated batches) and the peak resident memory of a fresh process that ran only it
    (``peak_mb``; ``base_mb``: that process before building the module, its imports done), on
    this process's cores with one torch thread."""
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    worker = context.Process(target=_module_worker, args=(name, setup, repeats, queue))
    worker.start()
    result = queue.get()
    worker.join()
    return result
