"""Summaries of roll-outs: the paper's Table 1 (distance) with pace against the car's reference
lap and, with ``--drive-on``, seed 000's infraction metrics, as text, JSON and a plot."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Sequence

import numpy as np

from racing.atomic import atomic_write_text
from racing.evaluation.reference import DrivenLap, ReferenceLap
from racing.evaluation.rollout import OFF_TRACK_MERGE_S, EpisodeCap, EpisodeResult
from racing.figures import pyplot, save_figure


def _per(km: float, count: int) -> float | None:
    """Kilometres per event; None when there was none (the km driven is then a lower bound)."""
    return round(km / count, 3) if count else None


def summarise(results: Sequence[EpisodeResult], driver: str = "sonar", cap: EpisodeCap = EpisodeCap()) -> list[dict]:
    """One row per track, in the order the tracks first appear in ``results``.

    ``lap_s`` is the mean of the completed laps and ``reference_lap_s`` the mean of their
    references (the first lap of an episode starts from rest, and so does its reference), so
    ``pace`` compares like with like; all three are None without a completed lap."""
    by_track: dict[str, list[EpisodeResult]] = {}
    for result in results:
        by_track.setdefault(result.track, []).append(result)
    rows = []
    for track, episodes in by_track.items():
        distances = np.array([e.distance_m for e in episodes])
        laps = [t for e in episodes for t in e.lap_times_s]
        references = [t for e in episodes for t in e.reference_times_s]
        km = float(distances.sum()) / 1000.0
        hours = sum(e.sim_time_s for e in episodes) / 3600.0
        off_track = sum(e.off_track_events for e in episodes)
        barrier = sum(e.barrier_contacts for e in episodes)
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
            "lap_s": round(float(np.mean(laps)), 2) if laps else None,
            "reference_lap_s": round(float(np.mean(references)), 2) if laps else None,
            "pace": round(sum(references) / sum(laps), 3) if laps else None,
            "reference_flying_lap_s": round(episodes[0].reference_lap_s, 2),
            "drive_share": round(float(np.mean([e.drive_share(cap) for e in episodes])), 3),
            "km": round(km, 3),
            "km_per_h": round(km / hours, 1) if hours > 0 else 0.0,
            "off_track_events": off_track,
            "km_per_off_track": _per(km, off_track),
            "barrier_contacts": barrier,
            "km_per_barrier_contact": _per(km, barrier),
            "ends": dict(sorted(Counter(e.end for e in episodes).items())),
        })
    return rows


def _km_per(row: dict, key: str) -> str:
    value = row[key]
    return f"{value:.1f}" if value is not None else f">{row['km']:.1f}"


def format_table(rows: Sequence[dict], cap: EpisodeCap) -> str:
    """A fixed-width table: roll-out distance per track and driver, with laps, pace and end
    reasons; with ``cap.drive_on`` also the share driven and km per off-track event and barrier contact."""
    header = (f"{'track':<14} {'split':<6} {'driver':<16} {'min m':>8} {'mean m':>8} {'max m':>8} "
              f"{'laps':>5} {'full lap':>9} {'km/h':>6} {'dsteer':>6} {'lap s':>7} {'ref s':>7} {'pace':>5}")
    if cap.drive_on:
        header += f" {'drive%':>6} {'km':>6} {'km/off':>7} {'km/bar':>7}"
    header += "  ends"
    lines = [header, "-" * len(header)]
    for r in rows:
        ends = ", ".join(f"{k} {v}" for k, v in r["ends"].items())
        full = f"{'yes' if r['full_lap'] else 'no'} {r['episodes_with_full_lap']}/{r['episodes']}"
        lap = (f"{r['lap_s']:>7.1f} {r['reference_lap_s']:>7.1f} {r['pace']:>5.2f}" if r["lap_s"] is not None
               else f"{'-':>7} {'-':>7} {'-':>5}")
        line = (f"{r['track']:<14} {r['split']:<6} {r['driver']:<16} {r['min_m']:>8.0f} {r['mean_m']:>8.0f} "
                f"{r['max_m']:>8.0f} {r['laps']:>5} {full:>9} {r['mean_speed_mps'] * 3.6:>6.0f} "
                f"{r['steer_change']:>6.3f} {lap}")
        if cap.drive_on:
            line += (f" {100 * r['drive_share']:>6.1f} {r['km']:>6.1f} {_km_per(r, 'km_per_off_track'):>7} "
                     f"{_km_per(r, 'km_per_barrier_contact'):>7}")
        lines.append(f"{line}  {ends}")
    lines.append(f"episodes capped at {cap.max_laps} laps or {cap.max_sim_time_s:.0f} simulated seconds; "
                 "distance is progress along the centre line; dsteer: mean change of the steering a step")
    lines.append("lap s: mean completed lap; ref s: the car's centre-line reference for the same laps (the first "
                 "from rest); pace = ref s / lap s")
    if cap.drive_on:
        lines.append(f"driving on off the road until a barrier: drive%: share of the capped episode driven; "
                     f"km/off: km per off-track event (touches within {OFF_TRACK_MERGE_S:.0f} s merged); km/bar: km "
                     "per barrier contact; >x: none in x km")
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
    """Per track, grouped by driver: mean roll-out distance (bars, min–max range) and pace; with
    ``cap.drive_on`` also km per off-track event (hatched where there was none: the km driven)."""
    plt = pyplot()
    tracks = list(dict.fromkeys(r["track"] for r in rows))
    drivers = list(dict.fromkeys(r["driver"] for r in rows))
    width = 0.8 / len(drivers)
    panels = 3 if cap.drive_on else 2
    fig, axes = plt.subplots(panels, 1, figsize=(max(6.0, 1.1 * len(tracks) + 2), 3.0 * panels + 0.6), sharex=True)
    for k, driver in enumerate(drivers):
        found = [r for r in rows if r["driver"] == driver]
        xs = np.array([tracks.index(r["track"]) + (k - (len(drivers) - 1) / 2) * width for r in found])
        colour = f"C{k}"
        means = np.array([r["mean_m"] for r in found])
        spread = [means - [r["min_m"] for r in found], [r["max_m"] for r in found] - means]
        axes[0].bar(xs, means, width, yerr=spread, capsize=3, label=driver, color=colour)
        axes[1].bar(xs, [r["pace"] or 0.0 for r in found], width, color=colour)
        if cap.drive_on:
            some = np.array([r["km_per_off_track"] is not None for r in found], dtype=bool)
            km = np.array([r["km_per_off_track"] if r["km_per_off_track"] is not None else r["km"] for r in found])
            axes[2].bar(xs[some], km[some], width, color=colour)
            axes[2].bar(xs[~some], km[~some], width, color=colour, alpha=0.5, hatch="//")
    axes[0].set_ylabel("roll-out distance [m]")
    axes[0].set_title(f"Roll-out distance, mean and min–max (cap {cap.max_laps} laps)"
                      + (", driving on off the road" if cap.drive_on else ""))
    axes[1].axhline(1.0, color="k", lw=0.8, ls="--")
    axes[1].set_ylim(0.0, max([1.1] + [1.05 * r["pace"] for r in rows if r["pace"] is not None]))
    axes[1].set_ylabel("pace (reference / lap)")
    if cap.drive_on:
        axes[2].set_yscale("log")
        axes[2].set_ylabel("km per off-track event\n(hatched: none in)")
    axes[-1].set_xticks(range(len(tracks)),
                        [f"{t}\n({next(r['split'] for r in rows if r['track'] == t)})" for t in tracks], fontsize=8)
    if len(drivers) > 1:
        axes[0].legend()
    fig.tight_layout()
    save_figure(fig, path)


def plot_reference(reference: ReferenceLap, path: str | Path, agent_laps: Sequence[DrivenLap] = ()) -> None:
    """The reference speed along the lap (flying, and from rest) under the cornering limit, with a
    driver's measured speed over it (:func:`~racing.evaluation.reference.driven_laps`)."""
    plt = pyplot()
    s = reference.centre_s_m
    fig, ax = plt.subplots(figsize=(11.0, 4.2))
    ax.plot(s, reference.limit_mps * 3.6, color="0.75", lw=0.8, label="cornering limit")
    ax.plot(s, reference.standing_speed_mps[:-1] * 3.6, color="k", lw=0.8, ls="--",
            label=f"reference from rest, {reference.standing_lap_s:.1f} s")
    ax.plot(s, reference.speed_mps * 3.6, color="k", lw=1.4, label=f"reference, {reference.lap_s:.1f} s")
    for k, lap in enumerate(agent_laps):
        ax.plot(lap.along_m, lap.speed_mps * 3.6, color=f"C{k}", lw=1.0, label=lap.label)
    ax.set_xlim(0.0, float(s[-1]))
    ax.set_ylim(0.0, reference.top_speed_mps * 3.6 * 1.08)
    ax.set_xlabel("distance along the centre line [m]")
    ax.set_ylabel("speed [km/h]")
    ax.set_title(f"{reference.track}: reference lap on the {reference.line} line, {reference.mean_speed_mps * 3.6:.0f} "
                 "km/h")
    ax.legend(fontsize=8, loc="lower right", ncols=2)
    fig.tight_layout()
    save_figure(fig, path)
