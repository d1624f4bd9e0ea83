"""A headless pybullet world built from a :class:`~racing.tracks.geometry.Track`.

Each track is built once into static triangle meshes. Visual surfaces (road, markings, kerbs,
barriers) are cut into chunks along the track, one visual-only body per surface kind and chunk,
so the camera can hide the chunks it cannot see (TinyRenderer's cost grows with the triangles it
is given, not with what is on screen). The grass is not a mesh: the world is flat, so every
camera pixel below the horizon that no surface covers is grass, and the camera fills it in
(drawing a ground plane under the road would double TinyRenderer's per-pixel cost). One
collision-only body holds the invisible walls at the edges of the drivable surface, which the
sonar rays hit; barrier contact is a geometric test against the barrier offsets. An env without
a camera keeps each of its tracks' worlds in its client and switches between them without a
rebuild (:class:`TrackWorlds`).

The drivable surface is the road plus its kerbs. Lateral offsets are measured from the centre
line, positive to the left.

On a track with heights every surface, kerb, barrier and edge wall follows the road: a point at
lateral offset ``d`` sits ``d * tan(banking)`` above the centre line's height (the banked plane
runs on past the road, as TORCS's ``tangent`` sides do), with each layer's small lift on top.
The grass the camera fills in is then the level ground below the horizon, under a road that may
run above or below it. A flat track builds exactly the world it built before heights.
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import tempfile
from collections import OrderedDict
from dataclasses import dataclass, fields
from enum import IntEnum
from pathlib import Path

import numpy as np
import pybullet
import scipy
from pybullet_utils.bullet_client import BulletClient
from scipy.spatial import cKDTree

from racing.atomic import atomic_write_text
from racing.configuration import check_fields, positive
from racing.tracks.cache import cache_dir, read_entry, write_entry
from racing.tracks.geometry import BRIDGE_CLEARANCE_M, Track


class Surface(IntEnum):
    """Segmentation classes of the camera's mask."""

    SKY = 0
    ROAD = 1
    MARKING = 2
    KERB = 3
    GRASS = 4
    BARRIER = 5


EDGE_GROUP = 1  # collision group of the drivable-edge walls (what the sonar sees)
PARKING_M = 10_000.0  # the edge walls of a track not being driven wait this far below: out of every ray's reach
EDGE_WALL_REACH_M = 25.0
"""On a track with heights the edge walls reach this far above and below their road: a ray cast
in the road's plane drifts off the road ahead, most in a banked turn (tan(bank) * d^2 / 2R: 2 m
50 m into a 100 m turn banked 10°), and must still meet the wall the road's own surface would.
Near a bridge each pass's walls stop midway between the two passes, 0.5 m above the middle."""
BRIDGE_WALL_RADIUS_M = 40.0
"""Walls within this of the other pass of a bridge (in plan) stop short of it."""


@dataclass(frozen=True)
class WorldConfig:
    kerb_width_m: float = 1.0
    runoff_m: float = 8.0  # grass between the kerb and the barrier, where there is room
    barrier_height_m: float = 1.0
    line_width_m: float = 0.4  # edge lines
    dash_length_m: float = 4.0
    dash_period_m: float = 12.0
    dash_width_m: float = 0.3
    kerb_block_m: float = 4.0  # length of each red or white kerb block
    chunk_length_m: float = 60.0
    mesh_max_segment_m: float = 10.0
    mesh_max_turn_rad: float = 0.08

    def __post_init__(self) -> None:
        check_fields(self)
        positive(self, *(f.name for f in fields(self)))


COLOURS = {
    "road": (0.22, 0.22, 0.24, 1.0),
    "marking": (0.97, 0.97, 0.97, 1.0),
    "kerb_red": (0.85, 0.1, 0.1, 1.0),
    "kerb_white": (0.97, 0.97, 0.97, 1.0),
    "grass": (0.32, 0.62, 0.25, 1.0),
    "barrier": (0.55, 0.6, 0.75, 1.0),
}
SURFACE_OF = {
    "road": Surface.ROAD,
    "marking": Surface.MARKING,
    "kerb_red": Surface.KERB,
    "kerb_white": Surface.KERB,
    "grass": Surface.GRASS,
    "barrier": Surface.BARRIER,
}
Z = {"grass": 0.0, "road": 0.02, "kerb_red": 0.025, "kerb_white": 0.025, "marking": 0.035}


MESH_FORMAT = 1


def mesh_cache_dir(track: Track, config: WorldConfig) -> Path:
    """Where this track's visual meshes are kept as OBJ files, keyed by geometry and config.

    Shapes are loaded from files because pybullet keeps the data of meshes passed as vertex
    arrays after a client disconnects (about 2.8 MB per world), while it caches file meshes.
    """
    key = hashlib.sha1()
    heights = (track.z_m, track.bank_rad) if track.elevated else ()
    for array in (track.xy_m, track.normal, track.width_left_m, track.width_right_m, track.curvature, *heights):
        key.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    if track.elevated:
        key.update(repr((EDGE_WALL_REACH_M, BRIDGE_WALL_RADIUS_M)).encode())
    key.update(repr((config, MESH_FORMAT)).encode())
    for root in (cache_dir(), _process_mesh_dir()):
        if root is None:  # RACING_CACHE_DIR="": no disk cache
            continue
        path = root / "meshes" / key.hexdigest()[:16]
        try:
            path.mkdir(parents=True, exist_ok=True)
            return path
        except OSError:  # an unwritable cache: this process's own directory will do
            continue
    raise OSError(f"no writable directory for the meshes of {track.name}")


@functools.cache
def _code_version() -> str:
    """A digest of what a world's layout is computed by: this module, and numpy and scipy."""
    digest = hashlib.sha256(f"numpy {np.__version__}, scipy {scipy.__version__}".encode())
    digest.update(Path(__file__).read_bytes())
    return digest.hexdigest()[:16]


@functools.cache
def _process_mesh_dir() -> Path:
    """With the disk cache off (``RACING_CACHE_DIR=""``) or unwritable: this process's own, removed at exit."""
    holder = tempfile.TemporaryDirectory(prefix="racing-meshes-")
    atexit.register(holder.cleanup)
    return Path(holder.name)


def write_obj(path: Path, vertices: np.ndarray, triangles: np.ndarray) -> None:
    """Write a Wavefront OBJ atomically (temp file, then rename), so readers never see half a mesh."""
    lines = [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(triangles).reshape(-1, 3)]
    atomic_write_text(path, "\n".join(lines) + "\n")


class TrackWorld:
    """The pybullet client and every body of one track."""

    def __init__(self, track: Track, client: BulletClient, config: WorldConfig = WorldConfig(),
                 visuals: bool = True) -> None:
        """``visuals=False`` builds only the edge walls the sonar sees: enough without a camera or renderer."""
        self.track = track
        self.config = config
        self.client = client
        c = config
        self.visuals = visuals
        self.kerb_left_m, self.kerb_right_m = self._kerb_widths()
        self.drivable_left_m = track.width_left_m + self.kerb_left_m
        self.drivable_right_m = track.width_right_m + self.kerb_right_m
        self._mesh_dir = mesh_cache_dir(track, config)
        (self.barrier_left_m, self.barrier_right_m), self._mesh_index = self._layout()
        self._mesh_count = 0
        self._surface_lut = np.full(1, Surface.SKY, dtype=np.uint8)
        self._chunk_bodies: list[list[int]] = []
        self._chunk_colours: list[list[tuple]] = []
        centres, radii = [], []
        for lo, hi in (self._chunks() if visuals else []):
            bodies, colours = self._build_chunk(lo, hi)
            self._chunk_bodies.append(bodies)
            self._chunk_colours.append(colours)
            pts = track.xy_m[lo:hi + 1] if hi < track.n_points else np.vstack([track.xy_m[lo:], track.xy_m[:1]])
            centre = pts.mean(axis=0)
            centres.append(centre)
            radii.append(float(np.linalg.norm(pts - centre, axis=1).max()) + c.runoff_m + 10.0)
        self.chunk_centres = np.array(centres).reshape(-1, 2)
        self.chunk_radii = np.array(radii)
        self._visible = np.ones(len(centres), dtype=bool)
        self.edge_body = self._build_edge_walls()
        for bodies in self._chunk_bodies:
            for body in bodies:  # set after all bodies exist: rays then skip the visual bodies
                self.client.setCollisionFilterGroupMask(body, -1, 0, 0)

    # --- construction -------------------------------------------------------------------
    def _kerb_widths(self) -> tuple[np.ndarray, np.ndarray]:
        t = self.track
        k = self.config.kerb_width_m
        with np.errstate(divide="ignore"):
            room = 0.9 / np.abs(t.curvature)
        left = np.where(t.curvature > 0, np.clip(room - t.width_left_m, 0.0, k), k)
        right = np.where(t.curvature < 0, np.clip(room - t.width_right_m, 0.0, k), k)
        return left, right

    def _layout(self) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
        """The barrier offsets and the mesh points, most of a sonar-only world's build (about 25 ms):
        kept beside the meshes, so each env and process that drives the track reads them back."""
        path = self._mesh_dir / "layout.json"
        key = {"world": _code_version(), "meshes": self._mesh_dir.name}
        entry = read_entry(path, key)
        if entry is not None and set(entry[1]) == {"barrier_left_m", "barrier_right_m", "mesh_index"}:
            arrays = entry[1]
            return (arrays["barrier_left_m"], arrays["barrier_right_m"]), arrays["mesh_index"].astype(np.int64)
        barriers, mesh_index = self._barrier_offsets(), self._mesh_points()
        write_entry(path, key, {}, {"barrier_left_m": barriers[0], "barrier_right_m": barriers[1],
                                    "mesh_index": mesh_index})
        return barriers, mesh_index

    def _barrier_offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """Barriers sit ``runoff_m`` beyond the kerbs, closer where another section is near."""
        t = self.track
        nominal_left = self.drivable_left_m + self.config.runoff_m
        nominal_right = self.drivable_right_m + self.config.runoff_m
        tree = cKDTree(t.xy_m)
        k = min(64, t.n_points)
        dist, idx = tree.query(t.xy_m, k=k)
        arc = np.abs(t.s_m[idx] - t.s_m[:, None])
        arc = np.minimum(arc, t.length_m - arc)
        other = arc > 2.0 * dist + 10.0
        if t.elevated:  # a pass a bridge's height above or below is no neighbour
            other &= np.abs(t.z_m[idx] - t.z_m[:, None]) < BRIDGE_CLEARANCE_M
        clearance = np.where(other, dist, np.inf).min(axis=1)
        with np.errstate(divide="ignore"):
            room = 0.9 / np.abs(t.curvature)
        left = np.minimum(nominal_left, 0.5 * clearance)
        right = np.minimum(nominal_right, 0.5 * clearance)
        left = np.where(t.curvature > 0, np.minimum(left, room), left)
        right = np.where(t.curvature < 0, np.minimum(right, room), right)
        left = np.maximum(left, self.drivable_left_m + 0.3)
        right = np.maximum(right, self.drivable_right_m + 0.3)
        return left, right

    def _mesh_points(self) -> np.ndarray:
        """Indices of the track points the meshes use: denser in turns, sparser on straights."""
        t = self.track
        c = self.config
        keep = [0]
        turn = 0.0
        run = 0.0
        step = t.length_m / t.n_points
        for i in range(1, t.n_points):
            turn += abs(t.curvature[i]) * step
            run += step
            if turn >= c.mesh_max_turn_rad or run >= c.mesh_max_segment_m:
                keep.append(i)
                turn = 0.0
                run = 0.0
        return np.array(keep)

    def _chunks(self) -> list[tuple[int, int]]:
        """Ranges of track indices [lo, hi] (hi may equal n_points: the start again)."""
        t = self.track
        n_chunks = max(1, int(round(t.length_m / self.config.chunk_length_m)))
        bounds = np.linspace(0, t.n_points, n_chunks + 1).round().astype(int)
        return [(int(bounds[k]), int(bounds[k + 1])) for k in range(n_chunks)]

    def _points(self, idx: np.ndarray, offset: np.ndarray, z: float) -> np.ndarray:
        t = self.track
        wrapped = idx % t.n_points
        xy = t.xy_m[wrapped] + t.normal[wrapped] * offset[wrapped][:, None]
        if t.elevated:
            lift = z[wrapped] if np.ndim(z) else z
            height = t.z_m[wrapped] + offset[wrapped] * np.tan(t.bank_rad[wrapped]) + lift
            return np.column_stack([xy, height])
        return np.column_stack([xy, np.full(len(idx), z)])

    def _ribbon(self, idx: np.ndarray, right: np.ndarray, left: np.ndarray, z: float):
        """Vertices and upward-facing triangles between two lateral offsets along ``idx``."""
        a = self._points(idx, right, z)
        b = self._points(idx, left, z)
        m = len(idx)
        verts = np.vstack([a, b])
        i = np.arange(m - 1)
        tris = np.stack([i, i + 1, m + i + 1, i, m + i + 1, m + i], axis=1)
        return verts, tris

    def _wall(self, idx: np.ndarray, offset: np.ndarray, z0: float, z1: float, facing_left: bool):
        a = self._points(idx, offset, z0)
        b = self._points(idx, offset, z1)
        m = len(idx)
        verts = np.vstack([a, b])
        i = np.arange(m - 1)
        if facing_left:
            tris = np.stack([i, m + i + 1, i + 1, i, m + i, m + i + 1], axis=1)
        else:
            tris = np.stack([i, i + 1, m + i + 1, i, m + i + 1, m + i], axis=1)
        return verts, tris

    def _visual_body(self, parts: list[tuple[np.ndarray, np.ndarray]], kind: str) -> int | None:
        parts = [p for p in parts if len(p[1])]
        if not parts:
            return None
        verts, tris, base = [], [], 0
        for v, t in parts:
            verts.append(v)
            tris.append(t + base)
            base += len(v)
        verts = np.vstack(verts)
        tris = np.vstack(tris)
        self._mesh_count += 1
        path = self._mesh_dir / f"{self._mesh_count:04d}_{kind}.obj"
        if not path.exists():
            write_obj(path, verts, tris)
        shape = self.client.createVisualShape(pybullet.GEOM_MESH, fileName=str(path), rgbaColor=COLOURS[kind])
        body = self.client.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=shape)
        self._register(body, SURFACE_OF[kind])
        return body

    def _register(self, body: int, surface: Surface) -> None:
        if body + 2 > len(self._surface_lut):
            grown = np.full(body + 2, Surface.SKY, dtype=np.uint8)
            grown[: len(self._surface_lut)] = self._surface_lut
            self._surface_lut = grown
        self._surface_lut[body + 1] = surface

    def _build_chunk(self, lo: int, hi: int) -> tuple[list[int], list[tuple]]:
        t = self.track
        c = self.config
        mesh = self._mesh_index
        idx = mesh[(mesh >= lo) & (mesh < hi)]
        idx = np.concatenate([[lo], idx[idx > lo], [hi]])
        wl, wr = t.width_left_m, t.width_right_m
        lw = c.line_width_m
        parts: dict[str, list] = {k: [] for k in ("road", "marking", "kerb_red", "kerb_white", "barrier")}
        parts["road"].append(self._ribbon(idx, -wr, wl, Z["road"]))
        parts["marking"].append(self._ribbon(idx, wl - 0.25 - lw, wl - 0.25, Z["marking"]))
        parts["marking"].append(self._ribbon(idx, -wr + 0.25, -wr + 0.25 + lw, Z["marking"]))
        half_dash = np.full(t.n_points, 0.5 * c.dash_width_m)
        fine = np.arange(lo, hi + 1)
        s = t.s_m[fine % t.n_points]
        for k in range(len(fine) - 1):
            if s[k] % c.dash_period_m < c.dash_length_m:
                parts["marking"].append(self._ribbon(fine[k:k + 2], -half_dash, half_dash, Z["marking"]))
        block = max(1, int(round(c.kerb_block_m / (t.length_m / t.n_points))))
        for k in range(lo, hi, block):
            seg = np.array([k, min(k + block, hi)])
            kind = "kerb_red" if (k // block) % 2 == 0 else "kerb_white"
            parts[kind].append(self._ribbon(seg, wl, wl + self.kerb_left_m, Z[kind]))
            parts[kind].append(self._ribbon(seg, -wr - self.kerb_right_m, -wr, Z[kind]))
        h = c.barrier_height_m
        parts["barrier"].append(self._wall(idx, self.barrier_left_m, 0.0, h, facing_left=False))
        parts["barrier"].append(self._wall(idx, -self.barrier_right_m, 0.0, h, facing_left=True))
        bodies, colours = [], []
        for kind, kind_parts in parts.items():
            body = self._visual_body(kind_parts, kind)
            if body is not None:
                bodies.append(body)
                colours.append(COLOURS[kind])
        return bodies, colours

    def _build_edge_walls(self) -> int:
        path = self._mesh_dir / "edge_walls.obj"
        if not path.exists():
            idx = np.concatenate([self._mesh_index, [self.track.n_points]])
            bottom, top = self._edge_wall_extents() if self.track.elevated else (-1.0, 3.0)
            v1, t1 = self._wall(idx, self.drivable_left_m, bottom, top, facing_left=False)
            v2, t2 = self._wall(idx, -self.drivable_right_m, bottom, top, facing_left=True)
            write_obj(path, np.vstack([v1, v2]), np.vstack([t1, t2 + len(v1)]))
        shape = self.client.createCollisionShape(pybullet.GEOM_MESH, fileName=str(path),
                                                 flags=pybullet.GEOM_FORCE_CONCAVE_TRIMESH)
        # without a visual shape of its own the body gets a render copy of the mesh (0.27 MB of a
        # sonar-only world's 0.65): there, where nothing renders, a speck of a sphere stands in
        visual = -1 if self.visuals else self.client.createVisualShape(pybullet.GEOM_SPHERE, radius=0.01)
        body = self.client.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, baseVisualShapeIndex=visual)
        self.client.setCollisionFilterGroupMask(body, -1, EDGE_GROUP, -1)
        # TinyRenderer draws a file-loaded collision mesh when a body has no visual; hide it
        self.client.changeVisualShape(body, -1, rgbaColor=(1.0, 1.0, 1.0, 0.0))
        self._register(body, Surface.SKY)
        return body

    def _edge_wall_extents(self) -> tuple[np.ndarray, np.ndarray]:
        """Each point's edge-wall bottom and top, metres from its road (see :data:`EDGE_WALL_REACH_M`)."""
        t = self.track
        bottom = np.full(t.n_points, -EDGE_WALL_REACH_M)
        top = np.full(t.n_points, EDGE_WALL_REACH_M)
        tree = cKDTree(t.xy_m)
        for i, near in enumerate(tree.query_ball_point(t.xy_m, BRIDGE_WALL_RADIUS_M)):
            near = np.asarray(near, dtype=int)
            arc = np.abs(t.s_m[near] - t.s_m[i])
            arc = np.minimum(arc, t.length_m - arc)
            other = near[(np.abs(t.z_m[near] - t.z_m[i]) >= BRIDGE_CLEARANCE_M) & (arc > 3.0 * BRIDGE_WALL_RADIUS_M)]
            if len(other):
                middle = (t.z_m[other] - t.z_m[i]) / 2.0 + 0.5
                top[i] = min(top[i], middle[middle > 0].min(initial=EDGE_WALL_REACH_M))
                bottom[i] = max(bottom[i], middle[middle < 0].max(initial=-EDGE_WALL_REACH_M))
        return bottom, top

    def park(self) -> None:
        """Take the edge walls out of the rays' way while another track is driven in this client:
        out of the rays' collision group, and far below, where the broadphase skips them. Each
        world has its own spot there: parked in one heap, after thousands of switches the
        broadphase tree made sonar reads 8% slower, spread out 5%."""
        spot = (PARKING_M * (1 + self.edge_body % 64), PARKING_M * (1 + self.edge_body // 64 % 64), -PARKING_M)
        self.client.resetBasePositionAndOrientation(self.edge_body, spot, (0.0, 0.0, 0.0, 1.0))
        self.client.setCollisionFilterGroupMask(self.edge_body, -1, 0, 0)

    def unpark(self) -> None:
        """Put the edge walls back as built (at the origin, exactly), for the rays to hit."""
        self.client.resetBasePositionAndOrientation(self.edge_body, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        self.client.setCollisionFilterGroupMask(self.edge_body, -1, EDGE_GROUP, -1)

    # --- use ------------------------------------------------------------------------------
    def surfaces(self, segmentation: np.ndarray) -> np.ndarray:
        """Map pybullet's body-id segmentation mask to :class:`Surface` classes (uint8)."""
        return self._surface_lut[segmentation + 1]

    def show_chunks_near(self, x: float, y: float, forward_x: float, forward_y: float, view_m: float) -> None:
        """Show only the chunks within ``view_m`` of (x, y) that are not wholly behind it."""
        d = self.chunk_centres - (x, y)
        dist = np.hypot(d[:, 0], d[:, 1])
        ahead = d[:, 0] * forward_x + d[:, 1] * forward_y
        visible = (dist - self.chunk_radii < view_m) & (ahead > -self.chunk_radii)
        self._set_visible(visible)

    def show_all_chunks(self) -> None:
        self._set_visible(np.ones_like(self._visible))

    def _set_visible(self, visible: np.ndarray) -> None:
        changed = np.flatnonzero(visible != self._visible)
        for k in changed:
            alpha = 1.0 if visible[k] else 0.0
            for body, colour in zip(self._chunk_bodies[k], self._chunk_colours[k]):
                self.client.changeVisualShape(body, -1, rgbaColor=(*colour[:3], alpha))
        self._visible = visible

    def remove(self) -> None:
        """Remove every body this world made.

        Call before disconnecting or resetting the client, so pybullet frees what it holds.
        """
        for bodies in self._chunk_bodies:
            for body in bodies:
                self.client.removeBody(body)
        self.client.removeBody(self.edge_body)
        self._chunk_bodies = []
        self._chunk_colours = []



class TrackWorlds:
    """The worlds of the tracks one env drives, in its one client: a switch of track without a rebuild.

    A sonar-only world is built on its track's first use in the env and kept, parked
    (:meth:`TrackWorld.park`) while other tracks are driven: switching back to it costs a tenth
    of a millisecond, where building it costs about 10 ms (its edge-wall mesh, from the OBJ file;
    the layout is read from the disk cache) and resetSimulation 1 ms more. pybullet frees a
    collision shape only at resetSimulation, not when its body is removed, so a client holds every
    world built in it: once ``max_kept`` have been built, the client is reset, the kept worlds go,
    and each is built again when it is next driven. Memory is so bounded by ``max_kept`` worlds
    (about 1 MB each), whatever the size of the pool. A world with visual meshes (for a camera or a
    renderer: hundreds of bodies) is rebuilt on each switch, as before.
    """

    def __init__(self, client: BulletClient, config: WorldConfig, visuals: bool, max_kept: int) -> None:
        self.client = client
        self.config = config
        self.visuals = visuals
        self.max_kept = max_kept
        self.active: TrackWorld | None = None
        self._kept: OrderedDict[str, TrackWorld] = OrderedDict()
        self._built = 0  # sonar-only worlds built since the client's last reset
        if not visuals:
            self._no_file_cache()

    def _no_file_cache(self) -> None:
        # each track's edge walls are a file of their own, read once per build: a cache of them would only grow
        self.client.setPhysicsEngineParameter(enableFileCaching=0)

    def activate(self, key: str, track: Track, keep: bool = True) -> TrackWorld:
        """The world of ``track`` (``key`` names it, as the env's track source), ready for the
        sensors. ``keep=False`` for a track not driven again (a fresh seed each episode): its
        world is removed, not parked, once another is activated."""
        if self.visuals:
            if self.active is not None:
                self.active.remove()
                self.client.resetSimulation()
            self.active = TrackWorld(track, self.client, self.config, visuals=True)
            return self.active
        world = self._kept.pop(key, None)
        if world is not None and world.track is not track:  # the source's track changed (a track file edited)
            if world is self.active:
                self.active = None
            world.remove()
            world = None
        if world is None and self._built >= self.max_kept:
            self.client.resetSimulation()  # frees every world's shapes: none is left in the client
            self._no_file_cache()
            self._kept.clear()
            self.active = None
            self._built = 0
        if self.active is not None and self.active is not world:
            if self.active in self._kept.values():
                self.active.park()
            else:
                self.active.remove()
        if world is None:
            world = TrackWorld(track, self.client, self.config, visuals=False)
            self._built += 1
        elif world is not self.active:
            world.unpark()
        if keep:
            self._kept[key] = world
        self.active = world
        return world
