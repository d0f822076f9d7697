"""Object placement for the benchmark's setups, and the static geometry around the objects.

Every setup places metric, Z-up objects (lowest point on z = 0, xy bounding-box centre at the
origin, as `efem_np.shapes` makes them and ``--meshes`` folders must hold them) on a table top at z = 0, or on
a floor for chairs:

- ``z``: upright with a random yaw, not touching;
- ``so3``: a uniformly random rotation, resting on the support, not touching;
- ``pile``: random rotations dropped one by one, straight down, until first contact with the
  support or an object already placed (no physics: an object stops where it first touches, so
  piles are denser and less stable than real ones, and nothing interpenetrates);
- ``tree``: mugs hanging by their handles on the branches of a mug tree, spread over its height;
- ``box``: ``z`` plus cuboid distractors, which belong to the background;
- ``shelf``: upright on the two levels of a shelf that is open on one side (-y) only;
- ``room`` (chairs): upright with a random yaw in a furnished room, a floor and four walls 2.6 m
  high, one or two tables on legs and a cabinet against a wall; chairs stand free or close to a
  table's sides, never under it, and apart from the walls (a ScanNet-like room; the cameras
  and the scan's holes are `efem_np.scenes.render`'s).

The layout is a pure function of the objects and a `np.random.Generator`; a placement is a
rotation, a translation and a uniform scale, ``world = R @ (s * p) + t``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import trimesh

from ..geometry.sampling import sample_surface
from ..geometry.sdf import raycasting_scene
from ._names import CHAIR_SETUPS, SETUPS

__all__ = ["SETUPS", "CHAIR_SETUPS", "Layout", "Placement", "layout_scene", "handle_hook"]


_GAP = 0.01          # free space kept between objects that must not touch (m, at table scale)
_DROP_GAP = 0.0005   # left between a dropped object and what it lands on, so the surfaces stay apart
_N_CONTACT = 3000    # surface samples per object for the drop-until-contact test


@dataclass
class Placement:
    """Where one object went: ``world = rotation @ (scale * p) + translation``."""

    rotation: np.ndarray
    translation: np.ndarray
    scale: float

    def matrix(self) -> np.ndarray:
        """The (4, 4) rigid pose (the scale is kept apart, as in the scene-file contract)."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    def apply(self, points: np.ndarray) -> np.ndarray:
        return (self.scale * np.asarray(points, np.float64)) @ self.rotation.T + self.translation


@dataclass
class Layout:
    """The result of `layout_scene`.

    Attributes
    ----------
    placements : list of Placement
        One per object, in the order given.
    background : list of (name, trimesh.Trimesh)
        Static geometry in world coordinates (table or floor, tree, shelf, distractor boxes).
    box_poses : (B, 4, 4) float64
        Poses of the distractor cuboids (``box`` only; centre and rotation).
    box_extents : (B, 3) float64
    cameras : str
        Which rig suits the scene: ``"corners"`` (the table-corner rig), ``"front"`` (shelf) or
        ``"room"`` (views from inside a room, `efem_np.scenes.render.room_rig`).
    support : {"table", "floor"}
    room_half : (2,) float64 or None
        Half the room's inner size in x and y (``room`` only; the room is centred on the origin).
    """

    placements: list
    background: list
    box_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    box_extents: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cameras: str = "corners"
    support: str = "table"
    room_half: np.ndarray | None = None


# ---------------------------------------------------------------------------------------------
# Small geometry helpers


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    # drawn from rng (not scipy's global state) so the scene is a function of the seed
    q = rng.normal(size=4)
    return Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()


def _box(extents, centre, rotation=None) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=np.asarray(extents, np.float64))
    tf = np.eye(4)
    if rotation is not None:
        tf[:3, :3] = rotation
    tf[:3, 3] = centre
    m.apply_transform(tf)
    return m


def _cylinder(p0, p1, radius, sections=16) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=radius, segment=np.array([p0, p1], np.float64), sections=sections)


def _surface_samples(mesh: trimesh.Trimesh, n: int, rng: np.random.Generator) -> np.ndarray:
    pts, _ = sample_surface(mesh, n, rng, pick="choice")
    return np.concatenate([pts, np.asarray(mesh.vertices, np.float64)[np.unique(mesh.faces)]])


def _first_hit(scene, origins: np.ndarray, direction) -> float:
    """Smallest distance along `direction` (unit) from any of `origins` to the scene; inf if none."""
    import open3d as o3d

    rays = np.concatenate([origins, np.broadcast_to(np.asarray(direction, np.float64), origins.shape)], axis=1)
    t = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy()
    return float(t.min()) if len(t) else math.inf


# ---------------------------------------------------------------------------------------------
# Setups


def _footprint_radius(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre of the xy bounding box and the radius of the xy disc around it holding all points."""
    lo, hi = points[:, :2].min(axis=0), points[:, :2].max(axis=0)
    c = 0.5 * (lo + hi)
    return c, float(np.linalg.norm(points[:, :2] - c, axis=1).max())


def _scatter(radii, rng, *, half_extent=None, gap=_GAP, keep_out=None, tries=300):
    """Centres for discs of `radii` that do not overlap, in a square (or an x-by-y rectangle, when
    `half_extent` is a pair) grown until they fit.

    `keep_out` is a list of (centre, radius) discs already taken. Returns (K, 2) centres.
    """
    radii = np.asarray(radii, np.float64)
    if half_extent is None:
        # a square about twice the discs' total area: loose enough that rejection sampling succeeds
        half_extent = max(0.5 * math.sqrt(2.0 * float(np.sum((2 * radii + gap) ** 2))), float(radii.max()) + gap)
    for _ in range(40):
        taken = list(keep_out or [])
        centres = []
        for r in radii:
            lim = half_extent - r
            for _ in range(tries):
                if np.ndim(lim):  # a rectangle (the room): both sides must hold the disc
                    c = rng.uniform(-lim, lim) if np.all(lim > 0) else np.zeros(2)
                else:
                    c = rng.uniform(-lim, lim, size=2) if lim > 0 else np.zeros(2)
                if all(np.linalg.norm(c - c2) >= r + r2 + gap for c2, r2 in taken):
                    break
            else:
                break
            taken.append((c, r))
            centres.append(c)
        if len(centres) == len(radii):
            return np.array(centres)
        half_extent *= 1.15
    raise RuntimeError("could not place the objects without overlap")  # pragma: no cover


def _rest_on(points_rot: np.ndarray, xy_centre_rot: np.ndarray, target_xy, z0: float) -> np.ndarray:
    """Translation putting rotated points' xy-box centre at `target_xy` and their lowest point at `z0`."""
    return np.array([target_xy[0] - xy_centre_rot[0], target_xy[1] - xy_centre_rot[1],
                     z0 - points_rot[:, 2].min()])


def _separate(objects, scales, rng, rotations, *, z0=0.0, gap=_GAP, extra_discs=None, half_extent=None):
    """Placements for objects resting on z = `z0`, pairwise apart by `gap`, each with its rotation."""
    rotated, discs = [], []
    for mesh, s, rot in zip(objects, scales, rotations):
        p = (s * np.asarray(mesh.vertices, np.float64)) @ rot.T
        c, r = _footprint_radius(p)
        rotated.append((p, c))
        discs.append(r)
    centres = _scatter(discs, rng, gap=gap, keep_out=extra_discs, half_extent=half_extent)
    return [Placement(rot, _rest_on(p, c, xy, z0), float(s))
            for (p, c), rot, s, xy in zip(rotated, rotations, scales, centres)]


def _drop(objects, scales, rng, *, support_z=0.0, spread=0.25, candidates=4):
    """Drop-until-contact pile: each object falls straight down onto the support or the pile.

    Of `candidates` random drops (rotation and xy) per object the one whose resting centre is
    lowest is kept: a crude stand-in for settling, without which every object would come to
    rest on the first one it touches and piles would grow into towers.
    """
    placements, placed_meshes, placed_samples = [], [], []
    sizes = [s * float(np.linalg.norm(m.extents)) for m, s in zip(objects, scales)]
    radius = spread * float(np.mean(sizes)) * math.sqrt(len(objects))
    for mesh, s in zip(objects, scales):
        local = _surface_samples(mesh, _N_CONTACT, rng) * s
        pile = raycasting_scene(placed_meshes)[0] if placed_meshes else None
        top = max([support_z] + [float(q[:, 2].max()) for q in placed_samples])
        best = None
        for _ in range(candidates):
            rot = _random_rotation(rng)
            p = local @ rot.T
            c, _ = _footprint_radius(p)
            ang, rad = rng.uniform(0, 2 * math.pi), radius * math.sqrt(rng.uniform())
            start = _rest_on(p, c, (rad * math.cos(ang), rad * math.sin(ang)), top + 0.05)  # clear of the pile
            pts = p + start
            drop = float(pts[:, 2].min()) - support_z
            world = trimesh.Trimesh((s * np.asarray(mesh.vertices)) @ rot.T + start, mesh.faces, process=False)
            if pile is not None:
                # down from the falling object onto the pile, and up from the pile onto the object: the
                # two directions together catch a corner of either poking between the other's samples
                drop = min(drop, _first_hit(pile, pts, (0.0, 0.0, -1.0)),
                           _first_hit(raycasting_scene([world])[0], np.concatenate(placed_samples), (0.0, 0.0, 1.0)))
            drop = max(drop - _DROP_GAP, 0.0)
            height = float(pts[:, 2].mean()) - drop
            if best is None or height < best[0]:
                best = (height, rot, start - np.array([0.0, 0.0, drop]), world, pts, drop)
        _, rot, t, world, pts, drop = best
        placements.append(Placement(rot, t, float(s)))
        placed_meshes.append(trimesh.Trimesh(world.vertices - [0.0, 0.0, drop], mesh.faces, process=False))
        placed_samples.append(pts - [0.0, 0.0, drop])
    return placements


def handle_hook(mesh: trimesh.Trimesh):
    """Where a mug hangs from: its handle's azimuth and a point inside the top of the handle.

    The body axis and radius are taken from the bottom slice (a handle rarely reaches the bottom),
    the handle is the azimuth where the mesh reaches farthest from that axis.

    Returns
    -------
    azimuth : float
        Radians, in the mesh frame.
    hook : (3,) float64
        In the mesh frame, rotated by ``-azimuth`` about z (so the handle points along +x).
    ok : bool
        False when nothing sticks out far enough to be a handle.
    """
    v = np.asarray(mesh.vertices, np.float64)
    z0, z1 = v[:, 2].min(), v[:, 2].max()
    h = z1 - z0
    bottom = v[v[:, 2] < z0 + 0.12 * h]
    axis = 0.5 * (bottom[:, :2].min(axis=0) + bottom[:, :2].max(axis=0))
    rel = v[:, :2] - axis
    rad = np.linalg.norm(rel, axis=1)
    # from the bottom slice too: tessellations of turned shapes may have no body vertex at mid height
    body = float(np.linalg.norm(bottom[:, :2] - axis, axis=1).max())
    azim = np.arctan2(rel[:, 1], rel[:, 0])
    bins = ((azim + math.pi) / (2 * math.pi) * 36).astype(int) % 36
    far = np.full(36, 0.0)
    np.maximum.at(far, bins, rad)
    b = int(np.argmax(far))
    ok = far[b] > 1.2 * body
    azimuth = float(azim[np.argmax(rad)])  # the handle's tip, finer than the bins
    d = np.angle(np.exp(1j * (azim - azimuth)))
    handle = v[(np.abs(d) < math.radians(25)) & (rad > body * 1.08)]
    if not ok or len(handle) == 0:
        return azimuth, np.array([axis[0], axis[1], z1]), False
    ht, hb = float(handle[:, 2].max()), float(handle[:, 2].min())
    r_hook = 0.5 * (body + float(far[b]))
    hook = _rot_z(-azimuth) @ np.array([axis[0] + r_hook * math.cos(azimuth), axis[1] + r_hook * math.sin(azimuth),
                                        ht - 0.25 * (ht - hb)])
    return azimuth, hook, True


def _tree(objects, scales, names, rng):
    """Mugs hanging by their handles from a mug tree's branches, three per level, levels staggered."""
    from scipy.spatial import cKDTree

    n = len(objects)
    if n > 9:
        raise ValueError(f"The tree setup hangs at most 9 mugs (three levels of three); got {n} objects")
    pole_r, branch_r, branch_len, tilt = 0.01, 0.004, 0.13, math.radians(25)
    reach = max(float(s * np.linalg.norm(m.extents)) for m, s in zip(objects, scales))  # hook to lowest point
    n_levels = (n + 2) // 3
    hook_z0 = reach + 0.03
    spacing = 0.75 * reach
    hooks = []
    offset = rng.uniform(0, 2 * math.pi)
    for i in range(n):
        level, slot = i % n_levels, i // n_levels
        # consecutive levels are turned by 60 degrees so a mug hangs between the two below it
        phi = offset + 2 * math.pi * slot / 3 + level * math.pi / 3
        hooks.append((phi, hook_z0 + level * spacing))
    pole_h = hook_z0 + (n_levels - 1) * spacing + 0.06
    branches, placements, taken = [], [], []
    for i, (mesh, s) in enumerate(zip(objects, scales)):
        azimuth0, hook, ok = handle_hook(mesh)
        if not ok:
            raise ValueError(f"The tree setup hangs mugs by their handle; object {names[i]!r} has no "
                             f"handle that sticks out of its body")
        local = _surface_samples(mesh, 1500, rng)
        canon = _rot_z(-azimuth0)
        com = canon @ np.asarray(mesh.vertices, np.float64).mean(axis=0)
        v = s * (com - hook)
        alpha = math.atan2(v[2], v[0]) + math.pi / 2  # turns the hook->centre vector straight down
        for attempt in range(60):
            jitter = 1.0 + attempt / 10  # widen the search when the first tries collide
            phi = hooks[i][0] + rng.uniform(-0.15, 0.15) * jitter
            hook_z = hooks[i][1] + rng.uniform(-0.01, 0.01) * jitter
            d = np.array([math.cos(phi), math.sin(phi), 0.0])
            along = math.cos(tilt) * d + [0.0, 0.0, math.sin(tilt)]
            root = np.array([0.0, 0.0, hook_z - 0.8 * branch_len * math.sin(tilt)])  # on the pole
            hook_w = root + 0.8 * branch_len * along
            sign = 1.0 if rng.uniform() < 0.5 else -1.0
            # the handle's hole axis (local y) along the branch; the body swings under the hook
            rot = _rot_z(phi - sign * math.pi / 2) @ _rot_y(alpha) @ canon
            t = hook_w - rot @ (s * (canon.T @ hook))
            pts = (s * local) @ rot.T + t
            clear = pts[:, 2].min() > 0.02 and np.linalg.norm(pts[:, :2], axis=1).min() > pole_r + 0.004
            if clear and taken:
                clear = cKDTree(np.concatenate(taken)).query(pts, k=1)[0].min() > 0.004
            if clear:
                break
        else:
            raise RuntimeError(f"could not hang {n} mugs on the tree without overlap; use fewer objects")
        taken.append(pts)
        placements.append(Placement(rot, t, float(s)))
        branches.append((f"tree_branch_{i}", _cylinder(root, root + branch_len * along, branch_r, 12)))
    base = [("tree_base", _cylinder([0, 0, 0], [0, 0, 0.015], 0.09, 32)),
            ("tree_pole", _cylinder([0, 0, 0], [0, 0, pole_h], pole_r))]
    return placements, base + branches


def _shelf_geometry(width, depth, level_h, board=0.02):
    """Two-level shelf open towards -y: bottom board on the table, a middle board, top, sides, back."""
    h = 2 * level_h + 3 * board
    parts = [("shelf_bottom", _box([width, depth, board], [0, 0, board / 2])),
             ("shelf_middle", _box([width, depth, board], [0, 0, board + level_h + board / 2])),
             ("shelf_top", _box([width, depth, board], [0, 0, h - board / 2])),
             ("shelf_back", _box([width, board, h], [0, depth / 2 + board / 2, h / 2])),
             ("shelf_left", _box([board, depth, h], [-width / 2 - board / 2, 0, h / 2])),
             ("shelf_right", _box([board, depth, h], [width / 2 + board / 2, 0, h / 2]))]
    return parts, [board, 2 * board + level_h]


def _shelf(objects, scales, rng):
    n = len(objects)
    rots = [_rot_z(rng.uniform(0, 2 * math.pi)) for _ in objects]
    radii, heights = [], []
    for m, s, r in zip(objects, scales, rots):
        p = (s * np.asarray(m.vertices, np.float64)) @ r.T
        radii.append(_footprint_radius(p)[1])
        heights.append(float(p[:, 2].max() - p[:, 2].min()))
    level_h = max(heights) + 0.04
    depth = max(0.2, 2 * max(radii) + 0.04)
    per_level = [list(range(0, n, 2)), list(range(1, n, 2))]
    width = max(0.5, max(sum(2 * radii[i] + _GAP for i in lv) for lv in per_level) * 1.6)
    parts, level_z = _shelf_geometry(width, depth, level_h)
    placements = [None] * n
    for lv, z0 in zip(per_level, level_z):
        if not lv:
            continue
        # objects stay inside the shelf: sample x along the board and y within its depth
        for _ in range(200):
            xs = [rng.uniform(-width / 2 + radii[i] + 0.01, width / 2 - radii[i] - 0.01) for i in lv]
            ys = [rng.uniform(-depth / 2 + radii[i] + 0.005, max(-depth / 2 + radii[i] + 0.005,
                                                                 depth / 2 - radii[i] - 0.01)) for i in lv]
            ok = all(math.hypot(xs[a] - xs[b], ys[a] - ys[b]) >= radii[lv[a]] + radii[lv[b]] + _GAP
                     for a in range(len(lv)) for b in range(a))
            if ok:
                break
        else:
            raise RuntimeError("could not place the objects on the shelf")  # pragma: no cover
        for k, i in enumerate(lv):
            p = (scales[i] * np.asarray(objects[i].vertices, np.float64)) @ rots[i].T
            c, _ = _footprint_radius(p)
            placements[i] = Placement(rots[i], _rest_on(p, c, (xs[k], ys[k]), z0), float(scales[i]))
    return placements, parts


_WALL_H = 2.6       # room height (m)
_WALL_T = 0.1       # wall thickness (m)


def _table(length, width, height, centre_xy, yaw) -> list:
    """A table as meshes: a 4 cm top and four 5 cm square legs set 5 cm in from its corners."""
    rot = _rot_z(yaw)
    c = np.array([centre_xy[0], centre_xy[1], 0.0])
    parts = [_box([length, width, 0.04], c + rot @ [0, 0, height - 0.02], rot)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            leg = [sx * (length / 2 - 0.075), sy * (width / 2 - 0.075), (height - 0.04) / 2]
            parts.append(_box([0.05, 0.05, height - 0.04], c + rot @ leg, rot))
    return parts


def _room(objects, scales, rng):
    """Chairs among the furniture of a room (the ``room`` setup)."""
    half = np.array([rng.uniform(2.0, 3.0), rng.uniform(1.75, 2.5)])
    hx, hy = half
    background = [("floor", _box([2 * hx + 2 * _WALL_T, 2 * hy + 2 * _WALL_T, 0.05], [0, 0, -0.025]))]
    for k, (ext, centre) in enumerate([([_WALL_T, 2 * hy + 2 * _WALL_T, _WALL_H], [hx + _WALL_T / 2, 0, _WALL_H / 2]),
                                       ([_WALL_T, 2 * hy + 2 * _WALL_T, _WALL_H], [-hx - _WALL_T / 2, 0, _WALL_H / 2]),
                                       ([2 * hx, _WALL_T, _WALL_H], [0, hy + _WALL_T / 2, _WALL_H / 2]),
                                       ([2 * hx, _WALL_T, _WALL_H], [0, -hy - _WALL_T / 2, _WALL_H / 2])]):
        background.append((f"wall_{k}", _box(ext, centre)))
    # a cabinet against a random wall
    depth, width, height = rng.uniform(0.4, 0.6), rng.uniform(0.8, 1.6), rng.uniform(0.8, 1.2)
    side = int(rng.integers(4))
    along = rng.uniform(-1, 1) * ((hy if side < 2 else hx) - width / 2 - 0.1)
    if side < 2:
        sign = 1 if side == 0 else -1
        cab_c, cab_ext = [sign * (hx - depth / 2), along], [depth, width, height]
    else:
        sign = 1 if side == 2 else -1
        cab_c, cab_ext = [along, sign * (hy - depth / 2)], [width, depth, height]
    background.append(("cabinet", _box(cab_ext, [cab_c[0], cab_c[1], height / 2])))
    # tables: each kept free as a row of discs along its length, so chairs can come close to its sides
    n_tables = int(rng.integers(1, 3))
    dims = [(rng.uniform(1.2, 1.8), rng.uniform(0.7, 0.9), rng.uniform(0.72, 0.76)) for _ in range(n_tables)]
    cab_r = 0.5 * math.hypot(*cab_ext[:2])
    table_centres = _scatter([0.5 * math.hypot(d[0], d[1]) for d in dims], rng, half_extent=half - 0.9, gap=0.9,
                             keep_out=[(np.asarray(cab_c), cab_r + 0.9)])
    keep_out = [(np.asarray(cab_c), cab_r)]
    for k, ((length, width, height), c) in enumerate(zip(dims, table_centres)):
        yaw = float(rng.choice([0.0, math.pi / 2])) + rng.normal(0, 0.05)
        for j, part in enumerate(_table(length, width, height, c, yaw)):
            background.append((f"table_{k}" if j == 0 else f"table_{k}_leg_{j}", part))
        axis = _rot_z(yaw)[:2, 0]
        n_discs = int(math.ceil(length / width))
        for t in np.linspace(-(length - width) / 2, (length - width) / 2, n_discs):
            keep_out.append((np.asarray(c) + t * axis, width / 2 * math.sqrt(2)))
    rots = [_rot_z(rng.uniform(0, 2 * math.pi)) for _ in objects]
    placements = _separate(objects, scales, rng, rots, gap=0.1, extra_discs=keep_out, half_extent=half - 0.05)
    return placements, background, half


def layout_scene(objects, scales, setup: str, rng, *, names=None, support: str = "table",
                 n_boxes=None) -> Layout:
    """Place `objects` for `setup`.

    Parameters
    ----------
    objects : list of trimesh.Trimesh
        In the object frame (metres, Z up, on z = 0). Not modified.
    scales : sequence of float
        Uniform scale of each object.
    setup : str
        One of `SETUPS` (table) or `CHAIR_SETUPS` (floor).
    rng : np.random.Generator
    names : list of str, optional
        For error messages.
    support : {"table", "floor"}
    n_boxes : int, optional
        Number of cuboid distractors for ``box`` (default 2-4).

    Returns
    -------
    Layout
    """
    names = names or [f"object {i}" for i in range(len(objects))]
    if support == "floor":
        floor = ("floor", _box([4.0, 3.0, 0.05], [0, 0, -0.025]))
        gap = 0.1
        if setup == "z":
            rots = [_rot_z(rng.uniform(0, 2 * math.pi)) for _ in objects]
            return Layout(_separate(objects, scales, rng, rots, gap=gap), [floor], support="floor")
        if setup == "so3":
            rots = [_random_rotation(rng) for _ in objects]
            return Layout(_separate(objects, scales, rng, rots, gap=gap), [floor], support="floor")
        if setup == "pile":
            return Layout(_drop(objects, scales, rng, spread=0.2), [floor], support="floor")
        if setup == "room":
            placements, background, half = _room(objects, scales, rng)
            return Layout(placements, background, cameras="room", support="floor", room_half=half)
        raise ValueError(f"The parameter `setup` must be one of {', '.join(map(repr, CHAIR_SETUPS))} for chairs; "
                         f"got {setup!r}")
    table = ("table", _box([1.4, 1.0, 0.03], [0, 0, -0.015]))
    if setup == "z":
        rots = [_rot_z(rng.uniform(0, 2 * math.pi)) for _ in objects]
        return Layout(_separate(objects, scales, rng, rots), [table])
    if setup == "so3":
        rots = [_random_rotation(rng) for _ in objects]
        return Layout(_separate(objects, scales, rng, rots), [table])
    if setup == "pile":
        return Layout(_drop(objects, scales, rng), [table])
    if setup == "tree":
        placements, parts = _tree(objects, scales, names, rng)
        return Layout(placements, [table] + parts)
    if setup == "box":
        nb = int(rng.integers(2, 5)) if n_boxes is None else int(n_boxes)
        extents = rng.uniform(0.05, 0.13, size=(nb, 3))
        boxes = [trimesh.creation.box(extents=e) for e in extents]
        for b in boxes:  # the box frame as the objects': lowest point on z = 0
            b.apply_translation([0, 0, b.extents[2] / 2])
        rots = [_rot_z(rng.uniform(0, 2 * math.pi)) for _ in range(len(objects) + nb)]
        # objects and boxes are scattered together, so boxes stand among the objects
        everything = _separate(list(objects) + boxes, list(scales) + [1.0] * nb, rng, rots)
        background, poses = [table], []
        for k, (b, pl) in enumerate(zip(boxes, everything[len(objects):])):
            world = trimesh.Trimesh(pl.apply(b.vertices), b.faces, process=False)
            background.append((f"box_{k}", world))
            pose = pl.matrix()
            pose[:3, 3] = pl.apply([[0, 0, b.extents[2] / 2]])[0]
            poses.append(pose)
        return Layout(everything[:len(objects)], background, np.array(poses).reshape(-1, 4, 4),
                      extents.reshape(-1, 3))
    if setup == "shelf":
        placements, parts = _shelf(objects, scales, rng)
        return Layout(placements, [table] + parts, cameras="front")
    raise ValueError(f"The parameter `setup` must be one of {', '.join(map(repr, SETUPS))}; got {setup!r}")
