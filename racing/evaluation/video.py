"""Record one episode as an MP4: the chase view with the rays and camera frame the driver's env measures."""

from __future__ import annotations

from pathlib import Path

import cv2

from racing.atomic import atomic_path
from racing.evaluation.rollout import Driver, EpisodeCap, EpisodeResult, episode_seed, make_eval_env, run_episode


def record_video(driver: Driver, track: str, seed: int, path: str | Path,
                 cap: EpisodeCap = EpisodeCap()) -> EpisodeResult:
    """Drive episode 0 of ``evaluate(..., seed=seed, cap=cap)`` on ``track`` and write it to ``path``
    at the control rate, one frame per step.

    The env is :func:`make_eval_env`'s with rendering on, and the episode seed is
    :func:`episode_seed`'s, so the video shows the episode the table reports: the same start, cap
    and result. The chase view draws the rays of a sonar env and the frame of a camera env (both
    for the pixel drivers); it shows no sensor the driver does not have.
    """
    env = make_eval_env(driver, track, cap, render_mode="rgb_array")
    control_hz = env.unwrapped.config.control_hz
    writer = None

    def write_frame(env, info) -> None:
        nonlocal writer
        frame = env.render()
        if writer is None:
            height, width = frame.shape[:2]
            writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), control_hz, (width, height))
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))

    try:
        with atomic_path(path, suffix=".mp4") as tmp:  # OpenCV picks the container from the name
            result = run_episode(driver, env, 0, episode_seed(seed, 0), on_step=write_frame)
            writer.release()
            writer = None
    finally:
        if writer is not None:
            writer.release()
        env.close()
    return result
