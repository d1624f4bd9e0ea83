"""``racing evaluate-oracle``: the Oracle's drivability maps and rays scored, beside SonarNet's rays.

Two measurements:

- :func:`score_frames`, on a dataset split's stored frames: the drivable-area IoU of the map
  in both reduce modes, its sweep over the threshold mode's ``t`` and the weighted mode's cut,
  and, per ray angle, the error of the rays measured on the map beside a SonarNet's on the same
  frames, and the soft cast's rays (the differentiable Oracle's) beside the hard ones. The probabilities are a segmenter checkpoint's, or the true segmentation's one-hot
  (``source="truth"``: the upper bound of the map path, not a pixel result).
- :func:`score_out_of_view`, in the env: the rays the camera cannot resolve, from each source
  (:data:`~racing.perception.oracle.rays.OUT_OF_VIEW`), on the same drive. Stored frames are two
  steps apart and carry only the newest frame's mask, so the memory grid, which integrates
  every frame, is measured live: the teacher drives on the true rays and every source sees the
  same frames.

It lives in coupling because that drive needs the sonar agent beside the perception modules,
and only coupling may see both.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from racing.perception.common.dataset import PerceptionData
from racing.perception.oracle.ipm import RayCaster
from racing.perception.oracle.scores import DRIVABLE_CUT, drivable_iou
from racing.perception.oracle.rays import OUT_OF_VIEW, OracleConfig, OracleRays, score_maps, truth_maps

SWEEP = tuple(round(float(t), 2) for t in np.arange(0.05, 1.0001, 0.05))
IN_VIEW_SHARE = 0.5  # an angle is "in view" when the map measures it (it is not open) on at least this share


def segmenter_probabilities(model, frames: np.ndarray, batch_size: int = 128) -> torch.Tensor:
    """Softmax class probabilities (N, C, H, W) of a SegNet on stacked frames, float16 to halve
    the memory of a whole split (probabilities need no more)."""
    out = []
    with torch.no_grad():
        for start in range(0, len(frames), batch_size):
            logits = model(torch.from_numpy(frames[start:start + batch_size])).logits
            out.append(torch.softmax(logits, 1).half())
    return torch.cat(out)


def _maps(probabilities: torch.Tensor | None, data: PerceptionData, config: OracleConfig, batch: int = 256):
    if probabilities is None:
        return truth_maps(data.segmentation, config)
    return torch.cat([score_maps(probabilities[k:k + batch].float(), config) for k in range(0, len(data), batch)])


def _soft_ranges(probabilities: torch.Tensor | None, data: PerceptionData, config: OracleConfig, camera,
                 max_range_m: float, batch: int = 256) -> np.ndarray:
    """The soft cast's ranges (N, R) in metres, on the maps the soft Oracle reads: the weighted
    reduce, unsmoothed (the cast folds ``config``'s smoothing in)."""
    caster = RayCaster(camera, data.ray_angles_deg, max_range_m, config.rays, kernel=config.kernel())
    maps = _maps(probabilities, data, replace(config, mode="weighted", smoothing_sigma_px=0.0))
    with torch.no_grad():
        return torch.cat([caster.soft_cast(maps[k:k + batch].float()) for k in range(0, len(maps), batch)]).numpy()


def score_frames(data: PerceptionData, probabilities: torch.Tensor | None, sonarnet_rays: np.ndarray | None,
                 config: OracleConfig, camera, max_range_m: float = 200.0) -> dict:
    """The IoU and ray report of one split; ``probabilities=None`` for the true segmentation."""
    truth = data.segmentation
    iou = {}
    for mode in ("threshold", "weighted"):
        iou[mode] = drivable_iou(_maps(probabilities, data, replace(config, mode=mode, smoothing_sigma_px=0.0)), truth)
        iou[f"{mode}_smoothed"] = drivable_iou(_maps(probabilities, data, replace(config, mode=mode,
                                                                                   smoothing_sigma_px=1.0)), truth)
    sweep = {"t": list(SWEEP), "threshold": [], "weighted_cut": []}
    if probabilities is not None:
        weighted = _maps(probabilities, data, replace(config, mode="weighted"))
        for t in SWEEP:
            sweep["threshold"].append(drivable_iou(_maps(probabilities, data, replace(config, mode="threshold", t=t)),
                                                   truth))
            sweep["weighted_cut"].append(drivable_iou(weighted, truth, cut=min(t, 0.999)))
    maps = _maps(probabilities, data, config)
    caster = RayCaster(camera, data.ray_angles_deg, max_range_m, config.rays)
    cast = caster.cast(maps)
    oracle_m = np.where(cast.clear, max_range_m, cast.range_m)
    true_m = data.sonar * max_range_m
    measured = ~cast.open
    soft_m = _soft_ranges(probabilities, data, config, camera, max_range_m)
    rays = []
    for k, angle in enumerate(data.ray_angles_deg):
        m = measured[:, k]
        row = {"angle_deg": angle, "measured_share": float(m.mean()),
               "in_view": bool(m.mean() >= IN_VIEW_SHARE),
               "oracle_mae_m": float(np.abs(oracle_m[m, k] - true_m[m, k]).mean()) if m.any() else None,
               "oracle_clear_share": float(cast.clear[:, k].mean())}
        row["soft_mae_m"] = float(np.abs(soft_m[m, k] - true_m[m, k]).mean()) if m.any() else None
        row["soft_hard_median_gap_m"] = float(np.median(np.abs(soft_m[m, k] - oracle_m[m, k]))) if m.any() else None
        edge = m & ~cast.clear[:, k]  # the map shows the edge (not only open road to its last row)
        row["edge_share"] = float(edge.mean())
        row["oracle_edge_mae_m"] = float(np.abs(oracle_m[edge, k] - true_m[edge, k]).mean()) if edge.any() else None
        if sonarnet_rays is not None:
            sn = sonarnet_rays[:, k] * max_range_m
            row["sonarnet_mae_m"] = float(np.abs(sn - true_m[:, k]).mean())
            row["sonarnet_mae_measured_m"] = float(np.abs(sn[m] - true_m[m, k]).mean()) if m.any() else None
            row["sonarnet_edge_mae_m"] = float(np.abs(sn[edge] - true_m[edge, k]).mean()) if edge.any() else None
        rays.append(row)
    in_view = [r for r in rays if r["in_view"]]
    beats = beats_edge = None
    if sonarnet_rays is not None:
        beats = [r["angle_deg"] for r in in_view if r["oracle_mae_m"] < r["sonarnet_mae_measured_m"]]
        beats_edge = [r["angle_deg"] for r in in_view if r["oracle_edge_mae_m"] is not None
                      and r["oracle_edge_mae_m"] < r["sonarnet_edge_mae_m"]]
    in_view_rays = measured & caster.in_view
    soft = {"temperature": config.rays.soft_temperature,
            "median_gap_to_hard_m": float(np.median(np.abs(soft_m - oracle_m)[in_view_rays])),
            "mae_m": float(np.abs(soft_m - true_m)[in_view_rays].mean()),
            "hard_mae_m": float(np.abs(oracle_m - true_m)[in_view_rays].mean())}
    return {"frames": len(data), "drivable_cut": DRIVABLE_CUT, "iou": iou, "smoothed_sigma_px": 1.0,
            "sweep": sweep, "rays": rays, "soft_cast": soft,
            "in_view_angles": [r["angle_deg"] for r in in_view], "oracle_beats_sonarnet_at": beats,
            "oracle_beats_sonarnet_where_edge_seen_at": beats_edge}


def score_out_of_view(agent_path: str | Path, tracks: Sequence[str], steps: int, config: OracleConfig,
                      segmenter=None, head=None, seed: int = 0) -> dict:
    """Per ray angle, the mean |error| (m) of each out-of-view source on the rays the map leaves
    open, over ``steps`` steps per track of the agent driving on the true rays (episodes restart
    where they end). ``head``: a SonarNet, for the ``head`` source."""
    from racing.agents.policy import SonarAgent
    from racing.envs.track_env import TrackEnv
    from racing.envs.wrappers import FrameStack

    agent = SonarAgent.load(agent_path)
    c = agent.env_config
    sources = [s for s in OUT_OF_VIEW if s != "head" or head is not None]
    errors = {s: [] for s in sources}
    opened = []
    for track in tracks:
        env = FrameStack(TrackEnv(track, observation="both", config=c.for_evaluation(None)), 3)
        base = env.unwrapped
        oracles = {s: OracleRays(c.camera, base.ray_angles_deg, c.max_range_m, replace(config, out_of_view=s),
                                 head if s == "head" else None) for s in sources}
        caster = next(iter(oracles.values())).caster
        n_rays = len(base.ray_angles_deg)
        observation, info = env.reset(seed=seed)
        for _ in range(steps):
            if segmenter is None:
                score_map = truth_maps(info["segmentation"][None], config)
            else:
                with torch.no_grad():
                    logits = segmenter(torch.from_numpy(observation["camera"][None])).logits
                score_map = score_maps(torch.softmax(logits, 1), config)
            s = base.car.state
            true = observation["sonar"][:n_rays] * c.max_range_m
            is_open = caster.cast(score_map).open[0]
            opened.append(is_open)
            for source, oracle in oracles.items():
                rays = oracle.rays(score_map, (s.vx, s.vy, s.r), 1.0 / c.control_hz, observation["camera"])
                errors[source].append(np.where(is_open, np.abs(rays * c.max_range_m - true), np.nan))
            observation, _, terminated, truncated, info = env.step(agent.act(observation["sonar"], info))
            if terminated or truncated:
                observation, info = env.reset()
                for oracle in oracles.values():
                    oracle.reset()
        env.close()
    opened = np.array(opened)
    table = []
    for k, angle in enumerate(base.ray_angles_deg):
        row = {"angle_deg": angle, "open_share": float(opened[:, k].mean())}
        for source in sources:
            e = np.array(errors[source])[:, k]
            row[f"{source}_mae_m"] = float(np.nanmean(e)) if np.isfinite(e).any() else None
        table.append(row)
    return {"tracks": list(tracks), "steps_per_track": steps, "seed": seed, "sources": sources, "rays": table}


def oracle_report(data_dir: str | Path, split: str, config: OracleConfig, camera, sonarnet_path: str | Path | None,
                  segmenter_path: str | Path | None = None, online_tracks: Sequence[str] = (),
                  online_steps: int = 300, agent_path: str | Path | None = None, seed: int = 0) -> dict:
    """:func:`score_frames` for the true segmentation (``"truth"``) and, given one, a segmenter
    (``"segmenter"``), beside the SonarNet at ``sonarnet_path`` (None: the shipped one where it
    was trained for the data's ray angles, else none); with ``online_tracks``, also
    :func:`score_out_of_view` (the agent at ``agent_path`` drives; it needs a SonarNet for the head)."""
    from racing.perception.common.checkpoint import PerceptionCheckpointError, load_perception
    from racing.perception.common.dataset import load_split
    from racing.perception.segmentation.model import load_segmenter
    from racing.perception.sonarnet.train import predict
    from racing.shipped import ray_cnn

    data = load_split(data_dir, split)
    given = sonarnet_path is not None
    sonarnet, metadata = load_perception(sonarnet_path if given else ray_cnn())
    angles = metadata.get("ray_angles_deg")
    if angles is not None and (len(angles) != len(data.ray_angles_deg) or not np.allclose(angles, data.ray_angles_deg)):
        if given:
            raise PerceptionCheckpointError(f"{sonarnet_path}: trained for ray angles {angles}; the data {data_dir} "
                                            f"has {list(data.ray_angles_deg)}")
        sonarnet = None
    rays = None if sonarnet is None else predict(sonarnet, data.frames)
    sonarnet_label = None if sonarnet is None else str(sonarnet_path if given else ray_cnn())
    report = {"data": str(data_dir), "split": split, "sonarnet": sonarnet_label, "config": asdict(config),
              "truth_smoothing_sigma_px": 0.0,  # oracle-truth's: see TRUTH_CONFIG
              "sources": {"truth": score_frames(data, None, rays, replace(config, smoothing_sigma_px=0.0), camera)}}
    segmenter = None
    if segmenter_path is not None:
        segmenter, _ = load_segmenter(segmenter_path)
        report["segmenter"] = str(segmenter_path)
        report["sources"]["segmenter"] = score_frames(data, segmenter_probabilities(segmenter, data.frames), rays,
                                                      config, camera)
    if online_tracks:
        report["out_of_view"] = score_out_of_view(agent_path, online_tracks, online_steps, config, segmenter,
                                                  sonarnet, seed)
        report["out_of_view"]["segmentation"] = "segmenter" if segmenter is not None else "truth"
    return report


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def format_report(report: dict) -> str:
    """The report's tables as text: IoU per source and mode, then the ray error per angle."""
    lines = [f"{'source':>10} {'threshold':>10} {'thr+smooth':>10} {'weighted':>9} {'wtd+smooth':>10}"]
    for label, scored in report["sources"].items():
        i = scored["iou"]
        lines.append(f"{label:>10} {i['threshold']:>10.4f} {i['threshold_smoothed']:>10.4f} {i['weighted']:>9.4f} "
                     f"{i['weighted_smoothed']:>10.4f}")
    lines.append("drivable-area IoU (score >= 0.5 against road+marking+kerb); smoothing: Gaussian sigma 1 px")
    if report["sonarnet"] is None:
        lines.append("no SonarNet beside it: none was trained for the data's ray angles")
    header = f"{'angle':>6} {'SonarNet':>9}"
    for label in report["sources"]:
        header += f" {label + ': oracle vs SonarNet (share)':>36} {'edge seen: oracle vs SonarNet (share)':>38}"
    oov = report.get("out_of_view")
    if oov:
        header += "".join(f" {s + ' (driven)':>16}" for s in oov["sources"])
    lines += ["", "mean |ray error| m per angle: SonarNet on every frame; the oracle on the frames where its map "
                  "measures the ray (their share; a ray still on road at the last resolved ground row reads the "
                  "full range), beside SonarNet on those frames, and on those where the map shows the edge"
              + ("; the out-of-view sources where the map leaves the ray open, driven" if oov else ""), header]
    for k, first in enumerate(next(iter(report["sources"].values()))["rays"]):
        line = f"{first['angle_deg']:>6.0f} {_number(first.get('sonarnet_mae_m')):>9}"
        for scored in report["sources"].values():
            r = scored["rays"][k]
            text = "-" if r["oracle_mae_m"] is None else (f"{r['oracle_mae_m']:.2f} vs "
                                                          f"{_number(r.get('sonarnet_mae_measured_m'))} "
                                                          f"({r['measured_share']:.2f})")
            line += f" {text:>36}"
            text = "-" if r["oracle_edge_mae_m"] is None else (f"{r['oracle_edge_mae_m']:.2f} vs "
                                                               f"{_number(r.get('sonarnet_edge_mae_m'))} "
                                                               f"({r['edge_share']:.2f})")
            line += f" {text:>38}"
        if oov:
            for source in oov["sources"]:
                v = oov["rays"][k][f"{source}_mae_m"]
                line += f" {'-' if v is None else f'{v:.2f}':>16}"
        lines.append(line)
    for label, scored in report["sources"].items():
        soft = scored["soft_cast"]
        lines.append(f"{label}: the soft cast (temperature {soft['temperature']:g}) is {soft['median_gap_to_hard_m']:.2f} m "
                     f"from the hard one in the median over the in-view rays it measures; mean |error| soft "
                     f"{soft['mae_m']:.2f} m, hard {soft['hard_mae_m']:.2f} m")
        if report["sonarnet"] is not None:
            lines.append(f"{label}: beats SonarNet at {scored['oracle_beats_sonarnet_at']} of the in-view angles "
                         f"{scored['in_view_angles']}; where its map shows the edge, at "
                         f"{scored['oracle_beats_sonarnet_where_edge_seen_at']}")
    return "\n".join(lines)


def frame_maps(data: PerceptionData, k: int, config: OracleConfig, segmenter=None) -> tuple[dict, str]:
    """Frame ``k``'s drivability maps for the figure: threshold mode, weighted mode and the
    configured mode smoothed (sigma 1 px unless configured), labelled; and the label of the one
    the rays are measured on (the configured one)."""
    if segmenter is None:
        probabilities, source = None, "true one-hot"
    else:
        probabilities, source = segmenter_probabilities(segmenter, data.frames[k:k + 1]).float(), "segmenter"
    one = PerceptionData(**{**{f: getattr(data, f) for f in data.__dataclass_fields__},
                            **{f: getattr(data, f)[k:k + 1] for f in ("frames", "segmentation", "sonar", "speed",
                                                                       "pose", "action", "teacher_action",
                                                                       "action_grad", "episode", "track")}})
    sigma = config.smoothing_sigma_px or 1.0
    maps, used = {}, None
    for mode, s in (("threshold", 0.0), ("weighted", 0.0), (config.mode, sigma)):
        label = f"{source}, {mode}" + (f" (t={config.t:g})" if mode == "threshold" else "") + \
            (f", smoothed σ={s:g} px" if s else "")
        maps[label] = _maps(probabilities, one, replace(config, mode=mode, smoothing_sigma_px=s))[0].numpy()
        if mode == config.mode and s == config.smoothing_sigma_px:
            used = label
    return maps, used


def frame_rays(data: PerceptionData, camera, maps: dict, used: str, config: OracleConfig,
               max_range_m: float = 200.0) -> tuple[np.ndarray, np.ndarray]:
    """The rays the Oracle measures on a frame's ``used`` map (from :func:`frame_maps`): their
    ranges in metres (the max range where clear to it), and whether each was measured (not open:
    the map shows where it ends)."""
    cast = RayCaster(camera, data.ray_angles_deg, max_range_m, config.rays).cast(maps[used][None])
    return np.where(cast.clear[0], max_range_m, cast.range_m[0]), ~cast.open[0]
