"""Rays measured on a drivability map: inverse perspective mapping onto the flat ground.

The camera's pose on the car and its pinhole are known (:class:`~racing.sim.sensors.CameraConfig`:
eye ``height_m`` up and ``forward_m`` ahead of the centre of mass, pitched by ``pitch_deg``,
square ``fov_deg``), and the world is flat, so every image pixel below the horizon is one
point of the ground and every ground point in view is one place in the image. Coordinates
here are the car's: ``forward`` along its heading and ``left`` across it, in metres from the
centre of mass, which is where the sonar's rays start.

:class:`RayCaster` puts sample points along each sonar ray, finer where the image is finer
(no two consecutive samples more than half a pixel apart), and stores, for each, the four
pixels around it and their bilinear weights. A map is first cut into drivable (score at least
the cut) and not; casting a batch is then one gather, the drivable share along every ray, and
the ray's reading is where it first falls below one half: midway between the last drivable
pixel and the first that is not, where an edge between them is expected. (Interpolating the
scores themselves would put a kerb (0.7) to grass (0) edge 30% of the way from the kerb pixel,
a bias of a few tenths of a metre at every range.) A ray can leave the view
before it meets an edge: through the image's side (the rays beyond about ±40°, which never
enter it, and the ±40° rays far out) or past the last row of ground before the horizon. The
cast says which rays are *open*, so their readings can come from elsewhere
(:class:`GroundMemory`, or a ray head).

:class:`GroundMemory` is the other source: a bird's-eye grid around the car that keeps what
earlier frames saw, carried along by the car's own motion (speed and yaw rate, the
odometer and the gyro), and overwritten wherever the current frame sees. The rays the
camera never sees (the sideways ones) are cast on it.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import scipy.sparse
import torch

from racing.configuration import check_fields, positive, require
from racing.perception.oracle.scores import DRIVABLE_CUT
from racing.sim.sensors import CameraConfig, ground_rows

MIN_RANGE_M = 0.05  # the first sample along each ray
SUBPIXELS = 32  # cv2.remap's fixed-point lookups resolve 1/32 of a pixel (INTER_TAB_SIZE)


def camera_basis(camera: CameraConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The eye (3,) and the camera's forward, right and up unit vectors in the car frame (forward,
    left, up): what :meth:`~racing.sim.sensors.Camera.view_matrix` builds with ``lookAt``."""
    pitch = math.radians(camera.pitch_deg)
    eye = np.array([camera.forward_m, 0.0, camera.height_m])
    forward = np.array([math.cos(pitch), 0.0, math.sin(pitch)])
    right = np.array([0.0, -1.0, 0.0])
    up = np.array([-math.sin(pitch), 0.0, math.cos(pitch)])
    return eye, forward, right, up


def _half_extents(camera: CameraConfig) -> tuple[float, float]:
    ty = math.tan(math.radians(camera.fov_deg) / 2.0)  # pybullet's fov is the vertical one
    return ty * camera.width_px / camera.height_px, ty


def ground_to_pixel(camera: CameraConfig, forward_m, left_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous frame coordinates (row, col) of ground points, in which pixel ``[i, j]`` of a
    rendered frame sits at (i, j), and the camera depth of each (positive in front of the eye).

    TinyRenderer samples each pixel at a corner of its cell, not the centre: pixel ``[i, j]``
    shows the scene at viewport x = j and y = H - 1 - i (y up), so normalised device coordinates
    are ``x = 2 j / W - 1`` and ``y = 1 - 2 (i + 1) / H``. With pixel centres instead, the
    drivable edges land half a pixel off, which at 20 m is a metre of range.
    """
    eye, f, r, u = camera_basis(camera)
    q = np.stack(np.broadcast_arrays(np.asarray(forward_m, float), np.asarray(left_m, float),
                                     np.zeros(np.shape(forward_m))), -1) - eye
    depth = q @ f
    tx, ty = _half_extents(camera)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_ndc = (q @ r) / (depth * tx)
        y_ndc = (q @ u) / (depth * ty)
    col = (x_ndc + 1.0) * camera.width_px / 2.0
    row = (1.0 - y_ndc) * camera.height_px / 2.0 - 1.0
    return row, col, depth


def pixel_to_ground(camera: CameraConfig, row, col) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground point (forward, left) of frame coordinates (as :func:`ground_to_pixel`'s) and whether
    they look below the horizon at all (else the point is NaN)."""
    eye, f, r, u = camera_basis(camera)
    tx, ty = _half_extents(camera)
    x_ndc = 2.0 * np.asarray(col, float) / camera.width_px - 1.0
    y_ndc = 1.0 - 2.0 * (np.asarray(row, float) + 1.0) / camera.height_px
    d = f + x_ndc[..., None] * tx * r + y_ndc[..., None] * ty * u
    ground = d[..., 2] < 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(ground, -eye[2] / d[..., 2], np.nan)
    return eye[0] + lam * d[..., 0], eye[1] + lam * d[..., 1], ground


class Lookup(NamedTuple):
    """Bilinear lookups of points in a raster, in :func:`cv2.remap`'s fixed-point form, and which
    points have all four surrounding cells (are inside)."""

    map1: np.ndarray  # int16 (…, 2): the cell (col, row) to the upper left
    map2: np.ndarray  # uint16: the sub-cell position, 1/32 of a cell
    inside: np.ndarray  # bool


def lookup(row: np.ndarray, col: np.ndarray, shape: tuple[int, int], allowed: np.ndarray | None = None) -> Lookup:
    """:class:`Lookup` of continuous (row, col) points (a 2-D array of them) in a (H, W) raster.
    ``allowed`` (H, W) bool: the cells a point may draw on (the image's ground rows); a point
    touching any other is outside."""
    h, w = shape
    row, col = np.atleast_2d(row), np.atleast_2d(col)
    finite = np.isfinite(row) & np.isfinite(col)
    r0 = np.floor(np.where(finite, row, -1.0)).astype(np.int64)
    c0 = np.floor(np.where(finite, col, -1.0)).astype(np.int64)
    inside = finite & (r0 >= 0) & (r0 + 1 < h) & (c0 >= 0) & (c0 + 1 < w)
    if allowed is not None:
        r, c = np.clip(r0, 0, h - 2), np.clip(c0, 0, w - 2)
        inside &= allowed[r, c] & allowed[r + 1, c] & allowed[r, c + 1] & allowed[r + 1, c + 1]
    x = np.where(inside, col, -8.0).astype(np.float32)
    y = np.where(inside, row, -8.0).astype(np.float32)
    map1, map2 = cv2.convertMaps(x, y, cv2.CV_16SC2)
    return Lookup(map1, map2, inside)


def sample(image: np.ndarray, points: Lookup) -> np.ndarray:
    """Bilinear values of a float32 (H, W) or (H, W, C) raster at the points (0 outside)."""
    return cv2.remap(image, points.map1, points.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=0.0)


class Cast(NamedTuple):
    """Rays cast on maps: each ray met an edge, is *clear* (known, without an edge, as far as it
    can be resolved) or *open* (it left the known area before an edge)."""

    range_m: np.ndarray  # (N, R): the edge's distance; else the last distance the ray was known to
    clear: np.ndarray  # (N, R) bool
    open: np.ndarray  # (N, R) bool


def first_crossing(scores: np.ndarray, known: np.ndarray, distance_m: np.ndarray, reach_m: np.ndarray,
                   cut: float = 0.5) -> Cast:
    """Where each ray's score first falls below ``cut`` at a known sample.

    ``scores``, ``known`` (N, R, S); ``distance_m`` (R, S), increasing along each ray; ``reach_m``
    (R,): a ray known, without a crossing, at or beyond this is clear. Unknown samples before
    the first known one are taken as drivable (the road under and just ahead of the car, below
    the image's bottom row). The crossing is linear between the last known sample at or above
    the cut and the first below; a ray that starts below the cut reads its first known sample.
    A ray with no crossing is clear or open, and reads the last distance it was known to.
    """
    below = known & (scores < cut)
    hit = below.any(-1)
    s = below.argmax(-1)[..., None]  # first below (0 where none)
    prev = np.maximum(s - 1, 0)
    d = np.broadcast_to(distance_m, scores.shape)
    p0, p1 = np.take_along_axis(scores, prev, -1)[..., 0], np.take_along_axis(scores, s, -1)[..., 0]
    d0, d1 = np.take_along_axis(d, prev, -1)[..., 0], np.take_along_axis(d, s, -1)[..., 0]
    interpolate = (s[..., 0] > 0) & np.take_along_axis(known, prev, -1)[..., 0] & (p0 >= cut)
    frac = np.where(interpolate, (p0 - cut) / np.maximum(p0 - p1, 1e-6), 1.0)
    crossing = np.where(interpolate, d0 + frac * (d1 - d0), d1)
    last_known = np.where(known, d, 0.0).max(-1)
    clear = ~hit & (last_known >= reach_m - 1e-6)
    return Cast(np.where(hit, crossing, last_known).astype(np.float32), clear, ~hit & ~clear)


def _thinned(row: np.ndarray, col: np.ndarray, max_px: float) -> np.ndarray:
    """Indices of points along a path in the image to keep so consecutive kept points are at
    most about ``max_px`` apart (by the path's length in pixels)."""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(row), np.diff(col)))])
    keep = np.searchsorted(arc, np.arange(0.0, arc[-1], max_px))
    return np.unique(np.concatenate([keep, [len(arc) - 1]]))


def _ground_allowed(camera: CameraConfig) -> np.ndarray:
    """(H, W) bool: the frame's ground rows, as the camera fills them (grass where nothing is drawn)."""
    return np.broadcast_to(ground_rows(camera.height_px, camera.fov_deg, camera.pitch_deg),
                           (camera.height_px, camera.width_px))


def drivable(score_maps, cut: float) -> np.ndarray:
    """Maps (N, H, W) cut into drivable (1) or not (0), float32."""
    maps = score_maps.numpy() if isinstance(score_maps, torch.Tensor) else np.asarray(score_maps)
    return (maps >= cut).astype(np.float32)


def bilinear_taps(row: np.ndarray, col: np.ndarray, inside: np.ndarray, shape: tuple[int, int],
                  kernel: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Flat pixel indices and weights (…, T) that read a (H, W) raster bilinearly at continuous
    (row, col) points: ``(raster.ravel()[taps] * weights).sum(-1)``, 0 where not ``inside``.

    With a (k, k) ``kernel`` (odd k), the taps read the raster smoothed first, as
    :func:`~racing.perception.oracle.scores.smooth` smooths it with replicated borders: a smoothed
    pixel is a fixed weighted sum of its neighbours, so a bilinear read of the smoothed raster
    is one of (k + 1)² pixels (T = (k + 1)²; 4 without a kernel).
    """
    h, w = shape
    r0 = np.floor(np.where(inside, row, 0.0)).astype(np.int64)
    c0 = np.floor(np.where(inside, col, 0.0)).astype(np.int64)
    fr = np.where(inside, row - r0, 0.0)
    fc = np.where(inside, col - c0, 0.0)
    corners = np.stack([(1 - fr) * (1 - fc), (1 - fr) * fc, fr * (1 - fc), fr * fc], -1).reshape(*row.shape, 2, 2)
    if kernel is None:
        half, spread = 0, corners
    else:
        kernel = np.flip(np.asarray(kernel, dtype=np.float64), (0, 1))  # smooth is a convolution
        k = kernel.shape[0]
        half = k // 2
        spread = np.zeros((*row.shape, k + 1, k + 1))
        for a in (0, 1):
            for b in (0, 1):
                spread[..., a:a + k, b:b + k] += corners[..., a, b, None, None] * kernel
    offsets = np.arange(spread.shape[-1]) - half
    rows = np.clip(r0[..., None, None] + offsets[:, None], 0, h - 1)
    cols = np.clip(c0[..., None, None] + offsets[None, :], 0, w - 1)
    taps = (rows * w + cols).reshape(*row.shape, -1)
    weights = np.where(inside[..., None], spread.reshape(*row.shape, -1), 0.0)
    return taps, weights


def read_matrix(row: np.ndarray, col: np.ndarray, inside: np.ndarray, shape: tuple[int, int],
                kernel: np.ndarray | None = None) -> scipy.sparse.csr_matrix:
    """:func:`bilinear_taps` of the points ``inside`` as a sparse (points, H·W) matrix: a raster's
    reads are ``matrix @ raster.ravel()`` (taps on one pixel, as replicated borders give, add up)."""
    taps, weights = bilinear_taps(row[inside], col[inside], np.ones(int(inside.sum()), bool), shape, kernel)
    rows = np.repeat(np.arange(len(taps)), taps.shape[-1])
    matrix = scipy.sparse.csr_matrix((weights.ravel(), (rows, taps.ravel())), shape=(len(taps), shape[0] * shape[1]))
    matrix.sum_duplicates()
    return matrix


def sparse_rows(matrix: scipy.sparse.csr_matrix, dtype: torch.dtype) -> torch.Tensor:
    """``matrix`` as a torch CSR tensor (its product with a dense tensor is differentiable in it)."""
    with warnings.catch_warnings():  # torch calls its CSR support beta, once a process; products are what is used
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        return torch.sparse_csr_tensor(torch.from_numpy(matrix.indptr.astype(np.int32)),
                                       torch.from_numpy(matrix.indices.astype(np.int32)),
                                       torch.from_numpy(matrix.data).to(dtype), matrix.shape, check_invariants=False)


@dataclass(frozen=True)
class RayCastConfig:
    cut: float = DRIVABLE_CUT  # a pixel scoring at least this is drivable
    candidate_step_m: float = 0.05  # the fine grid along each ray the samples are chosen from
    max_step_px: float = 0.5  # consecutive samples are at most this far apart in the image
    # the soft cast's cut is a sigmoid of this width (in score units) instead of a step: 0.05 keeps
    # its median gap to the hard cast at 0.6 m on the true segmentation's test frames (0.1 lets a
    # kerb's 0.7 leak: 16 m; 0.01 is the hard cast, with gradients only on pixels at the cut)
    soft_temperature: float = 0.05

    def __post_init__(self) -> None:
        check_fields(self)
        positive(self, "candidate_step_m", "max_step_px", "soft_temperature")
        require(0.0 < self.cut < 1.0, "cut", f"must be in (0, 1), not {self.cut}")


class RayCaster:
    """Sonar rays on a camera's drivability maps, by inverse perspective mapping (see the module).

    Samples in view are those whose four surrounding pixels are all ground rows, within the
    camera's ``view_distance_m`` (the renderer hides what is further) and ``far_m``. The camera
    is fixed on the car, so every sample reads the same pixels in every frame: they are
    precomputed as a table (:func:`read_matrix`), and a cast is one sparse product over a few
    thousand pixels, not a pass over the map. ``kernel``: the smoothing that :meth:`soft_cast`
    folds into its table, so it reads unsmoothed maps (the hard :meth:`cast` reads maps already
    smoothed, as it cuts them before sampling).
    """

    def __init__(self, camera: CameraConfig, angles_deg, max_range_m: float = 200.0,
                 config: RayCastConfig = RayCastConfig(), kernel=None) -> None:
        self.camera = camera
        self.angles_deg = tuple(float(a) for a in angles_deg)
        self.max_range_m = float(max_range_m)
        self.config = config
        shape = (camera.height_px, camera.width_px)
        allowed = _ground_allowed(camera)
        candidates = np.arange(MIN_RANGE_M, self.max_range_m + 1e-9, config.candidate_step_m)
        if candidates[-1] < self.max_range_m:
            candidates = np.append(candidates, self.max_range_m)
        eye = camera_basis(camera)[0]
        first_ground_row = int(np.argmax(allowed[:, 0]))
        per_ray, reach = [], []
        for angle in self.angles_deg:
            a = math.radians(angle)
            fwd, left = candidates * math.cos(a), candidates * math.sin(a)
            row, col, depth = ground_to_pixel(camera, fwd, left)
            far = np.hypot(fwd - eye[0], left - eye[1]) > min(camera.view_distance_m, camera.far_m)
            inside = lookup(row, col, shape, allowed).inside[0] & (depth > camera.near_m) & ~far
            k = np.flatnonzero(inside)
            if len(k) == 0:
                per_ray.append((np.array([MIN_RANGE_M]), np.array([np.nan]), np.array([np.nan])))
                reach.append(math.inf)
                continue
            kept = k[_thinned(row[k], col[k], config.max_step_px)]
            per_ray.append((candidates[kept], row[kept], col[kept]))
            after = k[-1] + 1  # the first candidate past the view: beyond the far limit, or off a side?
            through_far = after == len(candidates) or far[after] or row[after] < first_ground_row + 1
            reach.append(candidates[k[-1]] if through_far else math.inf)
        n = max(len(d) for d, _, _ in per_ray)
        pad = lambda x, fill: np.concatenate([x, np.full(n - len(x), fill)])  # noqa: E731
        self.distance_m = np.stack([pad(d, d[-1]) for d, _, _ in per_ray]).astype(np.float32)  # (R, S)
        row = np.stack([pad(r, np.nan) for _, r, _ in per_ray])
        col = np.stack([pad(c, np.nan) for _, _, c in per_ray])
        self.known = lookup(row, col, shape, allowed).inside  # (R, S): the samples in view
        # positions rounded to 1/32 pixel, as cv2's fixed-point maps round them, so the rays are
        # those the cv2 lookup gave, which the shipped pipeline's evaluations were driven with
        row, col = np.round(row * SUBPIXELS) / SUBPIXELS, np.round(col * SUBPIXELS) / SUBPIXELS
        # the table: for each sample in view, where it sits in (R, S) and the pixels it reads with
        # their weights, a sparse matrix: a cast's reads are one sparse product
        self._samples = np.flatnonzero(self.known)
        self._read = read_matrix(row, col, self.known, shape).astype(np.float32)
        # a ray still drivable at its last sample in view is clear if it left the view past the
        # last ground row (an edge further out is beyond what the image resolves), open if it
        # left by a side
        self.reach_m = np.asarray(reach, dtype=np.float32)
        self.in_view = self.known.any(-1)  # rays with any sample in view
        self._kernel = kernel
        self._soft: dict[torch.dtype, _SoftTables] = {}  # built on a dtype's first soft cast: the hard path never needs them

    def _check(self, maps) -> None:
        if maps.ndim != 3 or tuple(maps.shape[1:]) != (self.camera.height_px, self.camera.width_px):
            raise ValueError(f"score maps must be (N, {self.camera.height_px}, {self.camera.width_px}), "
                             f"not {tuple(maps.shape)}")

    def cast(self, score_maps) -> Cast:
        """Rays on a batch of maps (N, H, W), each cut into drivable or not, then sampled."""
        maps = drivable(score_maps, self.config.cut)
        self._check(maps)
        scores = np.zeros((len(maps), self.known.size), np.float32)
        scores[:, self._samples] = (self._read @ maps.reshape(len(maps), -1).T).T
        scores = scores.reshape(len(maps), *self.known.shape)
        return first_crossing(scores, np.broadcast_to(self.known, scores.shape), self.distance_m, self.reach_m)

    def soft_cast(self, score_maps: torch.Tensor) -> torch.Tensor:
        """:meth:`cast` made differentiable in the maps: the expected range (N, R) in metres of
        each ray on unsmoothed maps (N, H, W) in [0, 1].

        Each step of the hard cast gets its soft counterpart, so that the two agree where the
        maps are sure and part only where a pixel sits near the cut:

        - the pixels the samples read are smoothed (the table's ``kernel``) and cut softly,
          ``c = σ((m - cut) / τ)`` with ``τ`` the config's ``soft_temperature``;
        - each sample reads them bilinearly, ``s_k``, and is drivable with chance
          ``q_k = σ((s_k - cut) / τ)``;
        - a ray's first crossing is at sample ``k`` with chance ``Π_{j<k} q_j · (1 - q_k)``,
          and there it is the hard cast's linear crossing between samples ``k-1`` and ``k``;
        - a ray that crosses nowhere reads as :meth:`cast` reads it: the sonar's range if it
          left the view through the far limit (clear), else its last sample in view (open).

        The range is the sum of these over the samples (the expected depth of volume rendering
        over a soft first crossing). Rays out of view read their first sample's distance: what
        they read comes from elsewhere. As ``τ`` goes to 0 this is the hard cast.
        """
        self._check(score_maps)
        if score_maps.dtype not in (torch.float32, torch.float64):
            raise ValueError(f"score maps must be float32 or float64, not {score_maps.dtype}")
        if score_maps.dtype not in self._soft:
            self._soft[score_maps.dtype] = _SoftTables(self, self._kernel, score_maps.dtype)
        tables = self._soft[score_maps.dtype]
        cut, width = self.config.cut, 1.0 / self.config.soft_temperature
        pixels = torch.sigmoid((tables.smooth @ score_maps.flatten(1).T - cut) * width)  # (U, N) soft-cut pixels
        s = (tables.read @ pixels).T.reshape(len(score_maps), *self.known.shape)  # every sample's read
        q = torch.sigmoid((s - cut) * width + tables.unknown)  # samples out of view: drivable (q = 1)
        free = torch.cumprod(q, -1)  # Π_{j<=k} q_j
        # crossing_k: interpolated between samples k-1 and k where both are known, else d_k (k = 0 too)
        fraction = ((s[..., :-1] - cut) / (s[..., :-1] - s[..., 1:]).clamp_min(1e-6)).clamp(0.0, 1.0)
        crossing = torch.where(tables.interpolate, tables.d_prev + fraction * tables.step, tables.d_next)
        # Σ_k Π_{j<k} q_j (1 - q_k) crossing_k, summed by parts: crossing_0 + Σ_k free_k (crossing_(k+1) - crossing_k)
        # - free_last crossing_last; plus free_last times the reading with no crossing
        rises = torch.diff(crossing, dim=-1, prepend=tables.d[:, :1].expand(*free.shape[:-1], 1))
        return tables.d[:, 0] + (free[..., :-1] * rises).sum(-1) + free[..., -1] * (
            tables.no_crossing - crossing[..., -1])


class _SoftTables:
    """:meth:`RayCaster.soft_cast`'s tables in one dtype: ``smooth`` (U, H·W) gives the smoothed
    score of the U pixels the samples read (a plain pick without a kernel), ``read`` (R·S, U)
    the samples' bilinear reads of them (none out of view); and per sample (R, S) its distance, the step from the one
    before, whether a crossing there is interpolated, and per ray what it reads with no crossing."""

    def __init__(self, caster: RayCaster, kernel, dtype: torch.dtype) -> None:
        shape = (caster.camera.height_px, caster.camera.width_px)
        columns = caster._read.tocsc()
        used = np.flatnonzero(np.diff(columns.indptr) > 0)
        row, col = (u.astype(np.float64) for u in np.divmod(used, shape[1]))
        kernel = None if kernel is None else np.asarray(kernel, dtype=np.float64)
        self.smooth = sparse_rows(read_matrix(row, col, np.ones(len(used), bool), shape, kernel), dtype)
        every_sample = scipy.sparse.lil_matrix((caster.known.size, len(used)))  # rows of samples out of view stay empty
        every_sample[caster._samples] = columns[:, used].tocsr()
        self.read = sparse_rows(every_sample.tocsr().astype(np.float64), dtype)
        known = torch.from_numpy(caster.known)
        self.unknown = torch.where(known, 0.0, math.inf).to(dtype)  # added to a sample's logit
        self.d = torch.from_numpy(caster.distance_m).to(dtype)
        self.d_prev, self.d_next = self.d[:, :-1], self.d[:, 1:]  # samples k-1 and k for k >= 1
        self.step = self.d_next - self.d_prev
        self.interpolate = known[:, 1:] & known[:, :-1]
        last_known = np.where(caster.known, caster.distance_m, 0.0).max(-1)
        self.no_crossing = torch.from_numpy(np.where(np.isfinite(caster.reach_m), caster.max_range_m,
                                                     last_known)).to(dtype)


@dataclass(frozen=True)
class GroundMemoryConfig:
    cell_m: float = 0.4
    behind_m: float = 2.0  # the grid spans this far behind the car's centre (the ±90° rays start level with it) …
    ahead_m: float = 40.0  # … to this far ahead
    side_m: float = 30.0  # and this far to each side

    def __post_init__(self) -> None:
        check_fields(self)
        positive(self, "cell_m", "behind_m", "ahead_m", "side_m")
        cells = (self.behind_m + self.ahead_m) * 2 * self.side_m / self.cell_m ** 2
        require(cells <= 4e6, "cell_m", f"makes a grid of {cells:.0f} cells; keep it at most 4 million")


class GroundMemory:
    """A bird's-eye drivability grid in the car's frame, kept over frames by ego-motion.

    Channel 0 holds the drivable share, channel 1 how known a cell is (1 seen, 0 never; warped
    cells in between where they mix with unknown ones; known means at least one half). Each
    step, :meth:`carry` moves the grid by the car's motion since the last frame and
    :meth:`observe` writes the current frame's map wherever the camera sees the ground.
    :meth:`cast` casts rays on it.
    """

    def __init__(self, camera: CameraConfig, angles_deg, max_range_m: float = 200.0,
                 config: GroundMemoryConfig = GroundMemoryConfig(), cut: float = DRIVABLE_CUT) -> None:
        self.config = c = config
        self.camera = camera
        self.cut = cut
        self.forward_m = -c.behind_m + c.cell_m * np.arange(int(round((c.behind_m + c.ahead_m) / c.cell_m)) + 1)
        self.left_m = -c.side_m + c.cell_m * np.arange(int(round(2 * c.side_m / c.cell_m)) + 1)
        shape = (len(self.forward_m), len(self.left_m))
        fwd, left = np.meshgrid(self.forward_m, self.left_m, indexing="ij")
        row, col, depth = ground_to_pixel(camera, fwd, left)
        eye = camera_basis(camera)[0]
        seen = (depth > camera.near_m) & (np.hypot(fwd - eye[0], left - eye[1]) <= camera.view_distance_m)
        self._seen = lookup(np.where(seen, row, np.nan), np.where(seen, col, np.nan),
                            (camera.height_px, camera.width_px), _ground_allowed(camera))
        # rays on the grid: a sample every half cell, as far as the grid reaches
        self.angles_deg = tuple(float(a) for a in angles_deg)
        reach = min(max_range_m, math.hypot(max(c.ahead_m, c.behind_m), c.side_m))
        steps = np.arange(MIN_RANGE_M, reach, c.cell_m / 2)
        a = np.radians(self.angles_deg)[:, None]
        self._rays = lookup((steps * np.cos(a) - self.forward_m[0]) / c.cell_m,
                            (steps * np.sin(a) - self.left_m[0]) / c.cell_m, shape)
        self.distance_m = np.broadcast_to(steps, self._rays.inside.shape).astype(np.float32)
        self.reach_m = np.full(len(self.angles_deg), max_range_m, dtype=np.float32)  # never clear: the grid ends first
        self.grid = np.zeros((*shape, 2), np.float32)

    def reset(self) -> None:
        self.grid[:] = 0.0

    def carry(self, vx_mps: float, vy_mps: float, yaw_rate_rps: float, dt_s: float) -> None:
        """Move the grid into the car's new frame after it drove ``dt_s`` at these speeds (body frame)."""
        turn = yaw_rate_rps * dt_s
        half = 0.5 * turn  # the displacement's direction: the heading halfway through the step
        dx = (vx_mps * math.cos(half) - vy_mps * math.sin(half)) * dt_s
        dy = (vx_mps * math.sin(half) + vy_mps * math.cos(half)) * dt_s
        cos, sin = math.cos(turn), math.sin(turn)
        # the new grid's cell (i forward, j left) is at p = (x0 + i s, y0 + j s) in the new frame,
        # R(turn) p + (dx, dy) in the old; cv2 maps the new (col j, row i) to the old (j', i')
        x0, y0, s = self.forward_m[0], self.left_m[0], self.config.cell_m
        m = np.array([[cos, sin, (sin * x0 + cos * y0 + dy - y0) / s],
                      [-sin, cos, (cos * x0 - sin * y0 + dx - x0) / s]])
        self.grid = cv2.warpAffine(self.grid, m, (self.grid.shape[1], self.grid.shape[0]),
                                   flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                                   borderValue=0.0)

    def observe(self, score_map) -> None:
        """Write the current frame's map (H, W), cut into drivable or not, into every cell the camera sees."""
        values = sample(drivable(score_map, self.cut), self._seen)
        np.copyto(self.grid[..., 0], values, where=self._seen.inside)
        self.grid[..., 1][self._seen.inside] = 1.0

    def cast(self) -> Cast:
        """The rays on the grid (a batch of one). A cell's drivable share is read as share /
        knownness, so a cell half mixed with unknown ones keeps its own share."""
        values = sample(self.grid, self._rays)
        known = values[..., 1]
        score = values[..., 0] / np.maximum(known, 1e-6)
        is_known = (known >= 0.5) & self._rays.inside
        return first_crossing(score[None], is_known[None], self.distance_m, self.reach_m)


def birds_eye(score_map, camera: CameraConfig, ahead_m: float = 60.0, side_m: float = 30.0,
              cell_m: float = 0.2) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """A map (H, W) seen from above: (rows forward from far to near, columns left to right)
    cells of ``cell_m``, NaN where the camera does not see the ground; and its extent (left,
    right, near, far) in metres (left positive, as ``imshow`` takes it with the car at the bottom)."""
    fwd = np.arange(ahead_m, 0.0, -cell_m)
    left = np.arange(side_m, -side_m, -cell_m)
    f, lft = np.meshgrid(fwd, left, indexing="ij")
    row, col, depth = ground_to_pixel(camera, f, lft)
    eye = camera_basis(camera)[0]
    seen = (depth > camera.near_m) & (np.hypot(f - eye[0], lft - eye[1]) <= camera.view_distance_m)
    points = lookup(np.where(seen, row, np.nan), np.where(seen, col, np.nan), (camera.height_px, camera.width_px),
                    _ground_allowed(camera))
    values = sample(np.asarray(score_map, dtype=np.float32), points)
    return np.where(points.inside, values, np.nan), (side_m, -side_m, 0.0, ahead_m)
