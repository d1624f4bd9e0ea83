"""The Oracle's rays, frame by frame: class probabilities → drivability map → rays measured on it.

:class:`OracleRays` is the whole perception path of the ``oracle`` driver, with no ray
regression: a segmenter's class probabilities (or the true segmentation, as a perfect
segmenter's one-hot, for the ``oracle-truth`` diagnostic) are reduced to a drivability map
(:mod:`racing.perception.oracle.scores`), optionally smoothed, and the sonar rays are measured on it
by inverse perspective mapping (:mod:`racing.perception.oracle.ipm`). The rays the camera cannot
resolve (``open``: they leave the view by a side before meeting an edge, and the sideways
ones never enter it) come from one of three sources, :data:`OUT_OF_VIEW`:

- ``"memory"``: the bird's-eye grid of earlier frames carried along by the car's own motion
  (:class:`~racing.perception.oracle.ipm.GroundMemory`); where it knows nothing yet (the first
  metres from rest), the parallel-edge guess below;
- ``"head"``: a SonarNet ray CNN's prediction from the same frames;
- ``"parallel"``: the edge taken as parallel to the car's heading, at the lateral distance
  where the widest in-view ray on that side met it.

A ray still drivable where the image stops resolving the ground (past its last ground row,
about 100 m ahead) reads the sonar's full range, as a sonar reads open road.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from racing.configuration import check_fields, require
from racing.perception.oracle.ipm import Cast, GroundMemory, GroundMemoryConfig, RayCaster, RayCastConfig
from racing.perception.oracle.scores import MODES, DrivabilityScores, gaussian_kernel, reduce, smooth
from racing.sim.sensors import CameraConfig

OUT_OF_VIEW = ("memory", "head", "parallel")
RAY_CASTS = ("hard", "soft")


@dataclass(frozen=True)
class OracleConfig:
    """The path's settings, chosen on the dev split with models/segmenter-ce: the threshold mode
    at t = 0.5, smoothed by a 5×5 Gaussian of 1 px and cut at 0.5, had the lowest mean ray
    error over the in-view angles (5.94 m; the other modes and smoothings 5.95-6.01, cuts of 0.4
    or 0.6 7.15-7.20; models/oracle/choice_dev) and laps the dev track. (The weighted mode has the higher
    drivable-area IoU, 0.991 against 0.986; with an earlier, weaker segmenter it drove off the
    dev track where the threshold mode, which reads an unsure pixel as unsafe, lapped it.)"""

    mode: str = "threshold"  # the reduce mode: threshold or weighted
    t: float = 0.5  # the threshold mode's confidence
    smoothing_sigma_px: float = 1.0  # > 0: Gaussian kernel smoothing of this sigma (5×5 up to 1 px, 4 sigma wide beyond); 0: none
    out_of_view: str = "memory"  # where open rays come from: memory, head or parallel
    ray_cast: str = "hard"  # the in-view rays: the hard cut's first crossing, or the soft cast's expected one
    scores: DrivabilityScores = field(default_factory=DrivabilityScores)
    rays: RayCastConfig = field(default_factory=RayCastConfig)
    memory: GroundMemoryConfig = field(default_factory=GroundMemoryConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        require(self.mode in MODES, "mode", f"must be one of {', '.join(MODES)}, not {self.mode!r}")
        require(0.0 < self.t <= 1.0, "t", f"must be in (0, 1], not {self.t}")
        require(0.0 <= self.smoothing_sigma_px <= 8.0, "smoothing_sigma_px", f"must be in [0, 8], not "
                f"{self.smoothing_sigma_px}")
        require(self.out_of_view in OUT_OF_VIEW, "out_of_view",
                f"must be one of {', '.join(OUT_OF_VIEW)}, not {self.out_of_view!r}")
        require(self.ray_cast in RAY_CASTS, "ray_cast", f"must be one of {', '.join(RAY_CASTS)}, not {self.ray_cast!r}")

    def kernel(self) -> torch.Tensor | None:
        if self.smoothing_sigma_px == 0.0:
            return None
        half = max(2, int(math.ceil(2.0 * self.smoothing_sigma_px)))
        return gaussian_kernel(2 * half + 1, self.smoothing_sigma_px)


def score_maps(probabilities, config: OracleConfig) -> torch.Tensor:
    """Drivability maps (N, H, W) of class probabilities (N, C, H, W): reduced, then smoothed
    with replicated borders (zeros there would put an edge at the image's bottom row)."""
    maps = reduce(probabilities, config.mode, config.t, config.scores)
    kernel = config.kernel()
    return maps if kernel is None else smooth(maps, kernel, padding="replicate")


def truth_maps(masks, config: OracleConfig) -> torch.Tensor:
    """What :func:`score_maps` gives for the one-hot of true masks (N, H, W) in either mode: each
    pixel its class's score, smoothed as configured; a lookup instead of a 6-channel reduce."""
    maps = config.scores.vector()[torch.as_tensor(np.asarray(masks), dtype=torch.long)]
    kernel = config.kernel()
    return maps if kernel is None else smooth(maps, kernel, padding="replicate")


def parallel_edges(cast: Cast, angles_deg: np.ndarray, max_range_m: float) -> np.ndarray:
    """(N, R) ranges with every ray's edge parallel to the heading, at the lateral distance the
    widest ray on its side that met an edge found (``range · |sin angle|``); max range on a side
    where none did."""
    hit = ~cast.clear & ~cast.open
    s = np.abs(np.sin(np.radians(angles_deg)))
    lateral = cast.range_m * s
    out = np.full(cast.range_m.shape, max_range_m, dtype=np.float32)
    for side in (angles_deg > 0, angles_deg < 0):
        idx = np.flatnonzero(side)
        if not len(idx):
            continue
        order = idx[np.argsort(-s[idx])]  # widest first
        usable = hit[:, order] & (s[order] > 0.1)
        pick = np.where(usable.any(1), order[usable.argmax(1)], -1)
        width = np.where(pick >= 0, lateral[np.arange(len(pick)), np.maximum(pick, 0)], np.inf)
        with np.errstate(divide="ignore"):
            guess = np.minimum(width[:, None] / np.maximum(s[idx], 1e-6), max_range_m)
        out[:, idx] = guess
    return out


class OracleRays:
    """Per-episode state (the memory grid) and the whole path from probabilities to rays.

    ``head``: a SonarNet for ``out_of_view="head"`` (called on the stacked frames).
    """

    def __init__(self, camera: CameraConfig, angles_deg, max_range_m: float = 200.0,
                 config: OracleConfig = OracleConfig(), head=None) -> None:
        if config.out_of_view == "head" and head is None:
            raise ValueError("out_of_view='head' needs a ray CNN (head)")
        self.config = config
        self.angles_deg = np.asarray(angles_deg, dtype=float)
        self.max_range_m = float(max_range_m)
        self.caster = RayCaster(camera, angles_deg, max_range_m, config.rays)
        self.memory = GroundMemory(camera, angles_deg, max_range_m, config.memory, config.rays.cut) \
            if config.out_of_view == "memory" else None
        self.head = head.eval() if head is not None else None
        self._last_motion: tuple[float, float, float] | None = None

    def reset(self) -> None:
        if self.memory is not None:
            self.memory.reset()
        self._last_motion = None

    def rays(self, score_map, motion: tuple[float, float, float], dt_s: float,
             frames: np.ndarray | None = None) -> np.ndarray:
        """Normalised rays (R,) of one frame's map (1, H, W), torch or numpy; ``motion`` is the
        car's (vx, vy, yaw rate) now, in m/s and rad/s, ``dt_s`` the time since the last frame;
        ``frames`` the stacked frames, for the head."""
        cast = self.caster.cast(score_map)
        readings = np.where(cast.clear, self.max_range_m, cast.range_m)[0]
        open_ = cast.open[0]
        if self.config.ray_cast == "soft":  # the open rays stay the hard cast's, for the memory below
            with torch.no_grad():
                soft = self.caster.soft_cast(torch.as_tensor(np.asarray(score_map, dtype=np.float32)))[0].numpy()
            readings = np.where(open_, readings, soft)
        if open_.any() or self.memory is not None:
            readings = np.where(open_, self._out_of_view(cast, score_map, motion, dt_s, frames, open_), readings)
        self._last_motion = motion
        return np.clip(readings / self.max_range_m, 0.0, 1.0).astype(np.float32)

    def _out_of_view(self, cast: Cast, score_map, motion, dt_s: float, frames, open_: np.ndarray) -> np.ndarray:
        """Readings for the ``open_`` rays (the others are not read)."""
        source = self.config.out_of_view
        if source == "head":
            with torch.no_grad():
                return self.head(torch.from_numpy(np.asarray(frames)[None]))[0].numpy() * self.max_range_m
        if source == "parallel":
            return parallel_edges(cast, self.angles_deg, self.max_range_m)[0]
        if self._last_motion is not None:  # the motion over the step: the mean of its ends
            vx, vy, r = (0.5 * (a + b) for a, b in zip(self._last_motion, motion))
            self.memory.carry(vx, vy, r, dt_s)
        self.memory.observe(score_map[0])
        remembered = self.memory.cast()
        unknown = remembered.open[0]
        if not (unknown & open_).any():
            return remembered.range_m[0]
        # an edge the grid knows; else the grid's lower bound or the guess, whichever is further
        guess = parallel_edges(cast, self.angles_deg, self.max_range_m)[0]
        return np.where(unknown, np.maximum(remembered.range_m[0], guess), remembered.range_m[0])
