"""Loss weightings of the rays: how much each ray's error counts in the CNN's L2 loss.

- ``uniform``: every ray weighs 1, plain L2.
- ``heuristic``: ``w_i ∝ 1 + 3 (θ_i / 90°)²``, normalised to mean 1, so the ±90° rays weigh
  4× the forward one. The side rays measure the distance to the road edges beside the car,
  which is where the car is in its lane: the first thing a driver must get right, and read
  from the bottom corners of the frame, where the edges are small and easy to misplace.
- ``gradient``: per sample, ``w_ni = (|∂steer/∂sonar_i|_n + f·ḡ) / ((1 + f)·ḡ)``, where the
  gradient is the sonar agent's at that state (recorded by ``racing collect``), ``ḡ`` its mean
  magnitude over the training split and ``f`` a floor (0.1 by default) that keeps every ray
  in the loss. The mean weight is 1, so the three weightings give losses of one scale. Errors
  count where the agent's steering is sensitive to them: the paper's gradient weighting,
  kept per sample rather than averaged, since the sensitive rays change with the situation.
"""

from __future__ import annotations

import numpy as np

WEIGHTINGS = ("uniform", "heuristic", "gradient")
STEER = 0  # the steering component of the action


def heuristic_weights(angles_deg) -> np.ndarray:
    angles = np.abs(np.asarray(angles_deg, dtype=np.float64)) / 90.0
    weights = 1.0 + 3.0 * angles**2
    return (weights / weights.mean()).astype(np.float32)


def mean_steer_sensitivity(action_grad: np.ndarray) -> float:
    """ḡ: the mean |∂steer/∂sonar_i| over samples and rays."""
    value = float(np.abs(action_grad[:, STEER, :]).mean())
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError("the dataset's steering gradients are all zero or not finite; cannot weight by them")
    return value


def sample_weights(weighting: str, angles_deg, action_grad: np.ndarray, mean_sensitivity: float | None = None,
                   floor: float = 0.1) -> np.ndarray:
    """(N, R) float32 weights of each sample's ray errors under ``weighting``."""
    n = action_grad.shape[0]
    if weighting == "uniform":
        return np.ones((n, len(angles_deg)), dtype=np.float32)
    if weighting == "heuristic":
        return np.broadcast_to(heuristic_weights(angles_deg), (n, len(angles_deg))).astype(np.float32)
    if weighting == "gradient":
        g_bar = mean_sensitivity if mean_sensitivity is not None else mean_steer_sensitivity(action_grad)
        weights = (np.abs(action_grad[:, STEER, :]) + floor * g_bar) / ((1.0 + floor) * g_bar)
        return weights.astype(np.float32)
    raise ValueError(f"unknown weighting {weighting!r}; choose one of {', '.join(WEIGHTINGS)}")
