"""Summaries of roll-out distances: the paper's Table 1 as text, JSON and a plot."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Sequence

import numpy as np

from racing.evaluation.rollout import EpisodeCap, EpisodeResult
from racing.figures import pyplot, save_figure
from racing.tracks.io import atomic_write_text


def summarise(results: Sequence[EpisodeResult], driver: str = "sonar") -> list[dict]:
    """One row per track, in the order the tracks first appear in ``results``."""
    by_track: dict[str, list[EpisodeResult]] = {}
    for result in results:
        by_track.setdefault(result.track, []).append(result)
    rows = []
    for track, episodes in by_track.items():
        distances = np.array([e.distance_m for e in episodes])
        rows.append({
            "track": track,
            "split": episodes[0].split,
            "driver": driver,
            "episodes": len(episodes),
            "min_m": round(float(distances.min()), 1),
            "mean_m": round(float(distances.mean()), 1),
            "max_m": round(float(distances.max()), 1),
            "laps": int(sum(e.laps for e in episodes)),
            "full_lap": any(e.laps >= 1 for e in episodes),
            "episodes_with_full_lap": sum(e.laps >= 1 for e in episodes),
            "mean_speed_mps": round(float(np.mean([e.mean_speed_mps for e in episodes])), 2),
            "steer_change": round(float(np.mean([e.steer_change for e in episodes])), 3),
            "ends": dict(sorted(Counter(e.end for e in episodes).items())),
        })
    return rows


def format_table(rows: Sequence[dict], cap: EpisodeCap) -> str:
    """A fixed-width table: roll-out distance per track and driver, with laps and end reasons."""
    header = (f"{'track':<14} {'split':<6} {'driver':<16} {'min m':>8} {'mean m':>8} {'max m':>8} "
              f"{'laps':>5} {'full lap':>9} {'km/h':>6} {'dsteer':>6}  ends")
    lines = [header, "-" * len(header)]
    for r in rows:
        ends = ", ".join(f"{k} {v}" for k, v in r["ends"].items())
        full = f"{'yes' if r['full_lap'] else 'no'} {r['episodes_with_full_lap']}/{r['episodes']}"
        lines.append(f"{r['track']:<14} {r['split']:<6} {r['driver']:<16} {r['min_m']:>8.0f} {r['mean_m']:>8.0f} "
                     f"{r['max_m']:>8.0f} {r['laps']:>5} {full:>9} {r['mean_speed_mps'] * 3.6:>6.0f} "
                     f"{r['steer_change']:>6.3f}  {ends}")
    lines.append(f"episodes capped at {cap.max_laps} laps or {cap.max_sim_time_s:.0f} simulated seconds; "
                 "distance is progress along the centre line; dsteer: mean change of the steering a step")
    return "\n".join(lines)


def side_by_side(rows: Sequence[dict]) -> list[dict]:
    """Rows of several drivers ordered by track (first appearance), then driver: one block per track."""
    tracks = list(dict.fromkeys(r["track"] for r in rows))
    drivers = list(dict.fromkeys(r["driver"] for r in rows))
    return sorted(rows, key=lambda r: (tracks.index(r["track"]), drivers.index(r["driver"])))


def write_json(path: str | Path, rows: Sequence[dict], results: dict[str, Sequence[EpisodeResult]], cap: EpisodeCap,
               meta: dict) -> None:
    """The table rows and every episode, per driver (``results`` maps a driver's label to its episodes)."""
    document = {**meta, "cap": asdict(cap), "tracks": list(rows),
                "episodes": [{"driver": driver, **asdict(r), "mean_speed_mps": round(r.mean_speed_mps, 2)}
                             for driver, episodes in results.items() for r in episodes]}
    atomic_write_text(Path(path), json.dumps(document, indent=2) + "\n")


def plot_distances(rows: Sequence[dict], path: str | Path, cap: EpisodeCap) -> None:
    """Mean roll-out distance per track (bars) with the min–max range, grouped by driver."""
    plt = pyplot()
    tracks = list(dict.fromkeys(r["track"] for r in rows))
    drivers = list(dict.fromkeys(r["driver"] for r in rows))
    width = 0.8 / len(drivers)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(tracks) + 2), 4.2))
    for k, driver in enumerate(drivers):
        found = {r["track"]: r for r in rows if r["driver"] == driver}
        xs = [i + (k - (len(drivers) - 1) / 2) * width for i, t in enumerate(tracks) if t in found]
        means = np.array([found[t]["mean_m"] for t in tracks if t in found])
        lows = means - np.array([found[t]["min_m"] for t in tracks if t in found])
        highs = np.array([found[t]["max_m"] for t in tracks if t in found]) - means
        ax.bar(xs, means, width, yerr=[lows, highs], capsize=3, label=driver)
    ax.set_xticks(range(len(tracks)), [f"{t}\n({next(r['split'] for r in rows if r['track'] == t)})" for t in tracks],
                  fontsize=8)
    ax.set_ylabel("roll-out distance [m]")
    ax.set_title(f"Roll-out distance, mean and min–max (cap {cap.max_laps} laps)")
    if len(drivers) > 1:
        ax.legend()
    fig.tight_layout()
    save_figure(fig, path)
