"""Chairs: a union of closed convex parts (seat, legs or base, back, armrests), combined exactly.

Canonical frame: the chair faces +y (the sitter looks towards +y), so the back is on the −y side,
as in the ShapeNet-derived evaluation chairs. Sizes are metric: 0.75–1.1 m tall, seat top at
0.40–0.50 m.

Every part is a convex hull (rounded slabs, tapered or splayed legs, bars) or a swept tube (sled
rails, back supports), so each is a valid closed manifold; the chair is their boolean union.
"""

from __future__ import annotations

import numpy as np

from . import _mesh, _revolve

BASES = ("legs", "sled", "swivel", "pedestal")
BACKS = ("solid", "slats_v", "slats_h", "frame", "open_panel")


# ------------------------------------------------------------------------- outlines and slabs
def rounded_rect(a, b, rc, n_corner=6, taper=0.0):
    """(N, 2) convex outline of a rectangle with half sizes (a, b) and corner radius rc.

    `taper` widens the +y side (front) and narrows the −y side: x is scaled by 1 + taper·y/b.
    """
    rc = float(np.clip(rc, 0.0, 0.999 * min(a, b)))
    pts = []
    ca, cb = a - rc, b - rc
    for cx, cy, a0 in ((ca, cb, 0.0), (-ca, cb, 90.0), (-ca, -cb, 180.0), (ca, -cb, 270.0)):
        ang = np.radians(a0 + np.linspace(0.0, 90.0, n_corner))
        pts.append(np.stack([cx + rc * np.cos(ang), cy + rc * np.sin(ang)], 1))
    p = np.concatenate(pts)
    if taper:
        p[:, 0] *= 1.0 + taper * p[:, 1] / b
    return p


def ellipse(a, b, n=40):
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.stack([a * np.cos(t), b * np.sin(t)], 1)


def rounded_slab(outline, z0, z1, edge, n_round=3):
    """Convex slab between z0 and z1 with outline(delta) shrunk by delta, edges rounded by `edge`.

    `outline` is a callable delta → (N, 2) convex polygon. Returns a Manifold (a convex hull).
    """
    edge = float(min(edge, 0.45 * (z1 - z0)))
    rings = []
    for alpha in np.linspace(0.0, np.pi / 2, n_round + 1):
        inset = edge * (1.0 - np.sin(alpha))
        dz = edge * (1.0 - np.cos(alpha))
        poly = outline(inset)
        for z in (z0 + dz, z1 - dz):
            rings.append(np.column_stack([poly, np.full(len(poly), z)]))
    return _mesh.hull(np.concatenate(rings))


def frame_matrix(x_axis, y_axis, z_axis, origin):
    """3×4 affine matrix sending local unit axes to the given world vectors and 0 to `origin`."""
    return np.column_stack([x_axis, y_axis, z_axis, origin]).astype(np.float64)


def bar(p0, p1, r0, r1=None, squareness=2.0, segments=12):
    """A straight bar from p0 to p1 (rings normal to its axis, square-ish if squareness > 2)."""
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    axis = p1 - p0
    axis_n = axis / np.linalg.norm(axis)
    if abs(axis_n[2]) > 0.7:
        return _mesh.frustum(p0, p1, r0, r0 if r1 is None else r1, segments, squareness=squareness)
    u = np.cross([0.0, 0.0, 1.0], axis_n)
    u /= np.linalg.norm(u)
    w = np.cross(axis_n, u)
    return _mesh.frustum(p0, p1, r0, r0 if r1 is None else r1, segments, squareness=squareness, basis=(u, w))


def board(p, q, half, z0, z1):
    """A vertical board between xy points p and q, `half` thick either side, from z0 to z1."""
    p, q = np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)
    d = (q - p) / np.linalg.norm(q - p)
    n = np.array([-d[1], d[0]]) * half
    xy = np.array([p + n, p - n, q + n, q - n])
    return _mesh.hull(np.vstack([np.column_stack([xy, np.full(4, z)]) for z in (z0, z1)]))


def rail(x_in, y0, half_depth, z0, z1, radius):
    """A horizontal back rail between the posts (which stand at ±x_in), centred on depth y0."""
    return _mesh.rounded_box([-x_in - 0.004, y0 - half_depth, z0], [x_in + 0.004, y0 + half_depth, z1], radius, 6)


def rot_x(deg):
    a = np.radians(deg)
    return np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])


# ------------------------------------------------------------------------------------ sampling
def sample(rng):
    """All random parameters of one chair (a dict)."""
    base = BASES[rng.choice(len(BASES), p=[0.55, 0.12, 0.25, 0.08])]
    office = base in ("swivel",)
    hs = rng.uniform(0.40, 0.50)
    H = rng.uniform(0.75, 1.1) if not office else rng.uniform(0.85, 1.1)
    if rng.random() < 0.2 and not office:  # low backs
        H = rng.uniform(0.75, 0.85)
    hb = H - hs
    W = rng.uniform(0.40, 0.56)
    D = rng.uniform(0.38, 0.52)
    seat_shape = ("square", "round", "trapezoid")[rng.choice(3, p=[0.62, 0.14, 0.24])]
    if seat_shape == "round":
        D = W * rng.uniform(0.9, 1.05)
    ts = rng.uniform(0.05, 0.1) if office else rng.uniform(0.018, 0.07)
    back = BACKS[rng.choice(len(BACKS), p=[0.4, 0.17, 0.17, 0.13, 0.13])]
    if office:
        back = ("solid", "open_panel")[rng.choice(2, p=[0.8, 0.2])]
    return dict(
        base=base,
        hs=hs,
        hb=hb,
        W=W,
        D=D,
        seat_shape=seat_shape,
        ts=ts,
        seat_rc=rng.uniform(0.01, 0.09),
        seat_edge=rng.uniform(0.003, 0.5 * ts),
        taper=rng.uniform(0.05, 0.18),
        back=back,
        back_w=rng.uniform(0.75, 1.0),
        back_t=rng.uniform(0.015, 0.06) if not office else rng.uniform(0.04, 0.08),
        recline=rng.uniform(0.0, 18.0),
        back_curve=rng.uniform(0.0, 0.7) if rng.random() < 0.5 else 0.0,
        back_gap=rng.uniform(0.0, 0.12) if (office or rng.random() < 0.25) else 0.0,
        back_rc=rng.uniform(0.01, 0.08),
        n_slats=int(rng.integers(2, 7)),
        rail_h=rng.uniform(0.05, 0.14),
        slat=rng.uniform(0.008, 0.02),
        post=rng.uniform(0.012, 0.025),
        posts_from_legs=rng.random() < 0.5,
        leg_style=("straight", "tapered", "splayed")[rng.choice(3, p=[0.4, 0.3, 0.3])],
        leg_r=rng.uniform(0.011, 0.026),
        leg_square=rng.random() < 0.5,
        leg_taper=rng.uniform(0.45, 0.85),
        splay=rng.uniform(0.02, 0.08),
        inset=rng.uniform(0.012, 0.05),
        rungs=rng.random() < 0.4,
        rung_z=rng.uniform(0.1, 0.25),
        apron=rng.random() < 0.35,
        apron_h=rng.uniform(0.03, 0.08),
        arms=rng.random() < (0.5 if office else 0.3),
        arm_h=rng.uniform(0.17, 0.27),
        arm_w=rng.uniform(0.03, 0.07),
        arm_out=rng.uniform(-0.01, 0.05),
        arm_front=rng.uniform(0.0, 0.08),
        arm_post=rng.uniform(0.01, 0.02),
        sled_r=rng.uniform(0.009, 0.015),
        sled_out=rng.uniform(0.02, 0.08),
        n_arms=int(rng.choice([4, 5, 5, 5])),
        star_r=rng.uniform(0.27, 0.34),
        caster=rng.random() < 0.85,
        column_r=rng.uniform(0.018, 0.03),
        pedestal_r=rng.uniform(0.2, 0.27),
    )


# ----------------------------------------------------------------------------------- the parts
def seat_outline(c):
    a, b = c["W"] / 2, c["D"] / 2
    if c["seat_shape"] == "round":
        return lambda d: ellipse(a - d, b - d)
    taper = c["taper"] if c["seat_shape"] == "trapezoid" else 0.0
    return lambda d: rounded_rect(a - d, b - d, c["seat_rc"] - d, taper=taper)


def seat(c):
    z1 = c["hs"]
    return rounded_slab(seat_outline(c), z1 - c["ts"], z1, c["seat_edge"])


def leg_positions(c):
    """(4, 2) xy of the leg tops: front-right, front-left, back-left, back-right (front is +y)."""
    a, b = c["W"] / 2 - c["inset"] - c["leg_r"], c["D"] / 2 - c["inset"] - c["leg_r"]
    if c["seat_shape"] == "round":
        rad = min(a, c["D"] / 2 - c["inset"] - c["leg_r"])
        s = rad / np.sqrt(2.0)
        return np.array([[s, s], [-s, s], [-s, -s], [s, -s]])
    taper = c["taper"] if c["seat_shape"] == "trapezoid" else 0.0
    xs = a * (1.0 + 0.9 * taper * np.array([1.0, 1.0, -1.0, -1.0]))
    return np.stack([xs * np.array([1, -1, -1, 1]), np.array([b, b, -b, -b])], 1)


def four_legs(c):
    parts = []
    top_z = c["hs"] - 0.5 * c["ts"]
    sq = 6.0 if c["leg_square"] else 2.0
    tops = leg_positions(c)
    bottoms = tops.copy()
    r_top, r_bot = c["leg_r"], c["leg_r"]
    if c["leg_style"] == "tapered":
        r_bot = c["leg_r"] * c["leg_taper"]
    elif c["leg_style"] == "splayed":
        bottoms = tops + np.sign(tops) * c["splay"] * np.array([0.8, 1.0])
        r_bot = c["leg_r"] * (0.7 + 0.3 * c["leg_taper"])
    for t, bt in zip(tops, bottoms):
        parts.append(_mesh.frustum([bt[0], bt[1], 0.0], [t[0], t[1], top_z], r_bot, r_top, 16, squareness=sq))

    def at(i, z):  # leg centre at height z
        f = z / top_z
        return np.array([*(bottoms[i] + f * (tops[i] - bottoms[i])), z])

    if c["rungs"]:
        zr = c["rung_z"]
        rr = max(0.45 * min(r_top, r_bot), 0.0065)
        for i, j in ((0, 3), (1, 2)):  # sides: front to back
            parts.append(bar(at(i, zr), at(j, zr), rr, segments=10))
        parts.append(bar(at(0, zr + 0.03), at(1, zr + 0.03), rr, segments=10))  # front
    if c["apron"]:  # boards under the seat edges, between the leg tops
        z_hi = c["hs"] - 0.5 * c["ts"]
        z_lo = c["hs"] - c["ts"] - c["apron_h"]
        for i, j in ((0, 1), (1, 2), (2, 3), (3, 0)):
            parts.append(board(at(i, z_lo)[:2], at(j, z_lo)[:2], 0.4 * r_top, z_lo, z_hi))
    return parts, tops, top_z


def sled(c):
    """Two side rails: floor runner plus uprights, swept as rounded tubes in the yz plane."""
    r = c["sled_r"]
    m = c["inset"] + r
    if c["seat_shape"] == "round":
        yb, yf = -0.55 * c["D"] / 2, 0.55 * c["D"] / 2
    else:
        yb, yf = -(c["D"] / 2 - m - 0.01), c["D"] / 2 - m - 0.01
    x = min(inside_x(c, yb, m), inside_x(c, yf, m))
    z_top = c["hs"] - 0.5 * c["ts"]
    ctrl = np.array([[yf - 0.02, z_top], [yf + c["sled_out"], r], [yb - 0.5 * c["sled_out"], r], [yb, z_top]])
    path = _revolve.fillet_polyline(ctrl, [0.06, 0.06], arc_points=10)
    path = _mesh.resample_polyline(path, 48)
    parts = []
    for s in (1.0, -1.0):
        pts = np.stack([np.full(len(path), s * x), path[:, 0], path[:, 1]], 1)
        parts.append(_mesh.tube(pts, r, r, segments=12, binormal=(1.0, 0.0, 0.0)))
    parts.append(bar([x, yb + 0.05, z_top - 0.5 * c["ts"]], [-x, yb + 0.05, z_top - 0.5 * c["ts"]], 0.8 * r))
    return parts


def swivel(c):
    """Star base with casters or glides, gas column, seat mechanism."""
    parts = []
    n, R = c["n_arms"], c["star_r"]
    wheel_r = 0.025 if c["caster"] else 0.0
    z_end = 2.0 * wheel_r + 0.01 if c["caster"] else 0.012
    hub_z = z_end + 0.05
    hub_r = 0.045
    parts.append(_mesh.frustum([0, 0, hub_z - 0.03], [0, 0, hub_z + 0.03], hub_r, 0.8 * hub_r, 20))
    for k in range(n):
        a = 2 * np.pi * k / n + np.pi / 2
        d = np.array([np.cos(a), np.sin(a), 0.0])
        p0 = np.array([0, 0, hub_z]) + 0.02 * d
        p1 = R * d + [0, 0, z_end]
        parts.append(bar(p0, p1, 0.022, 0.013, squareness=3.0, segments=10))
        if c["caster"]:
            stem = R * d + [0, 0, z_end]
            parts.append(_mesh.frustum(stem + [0, 0, -0.012], stem + [0, 0, 0.01], 0.012, 0.012, 10))
            side = np.cross([0.0, 0.0, 1.0], d)
            wc = R * d + [0, 0, wheel_r] - 0.012 * d
            parts.append(bar(wc - 0.012 * side, wc + 0.012 * side, wheel_r, segments=16))
            parts.append(bar(wc + [0, 0, 0.0], stem + [0, 0, -0.008], 0.008, segments=8))
        else:
            parts.append(_mesh.frustum(R * d, R * d + [0, 0, z_end + 0.005], 0.02, 0.015, 12))
    seat_bottom = c["hs"] - c["ts"]
    zc = seat_bottom - 0.05
    shroud = 1.5 * c["column_r"]
    parts.append(_mesh.frustum([0, 0, hub_z], [0, 0, hub_z + 0.16], shroud, shroud, 16))
    parts.append(_mesh.frustum([0, 0, hub_z + 0.1], [0, 0, zc + 0.01], c["column_r"], c["column_r"], 16))
    parts.append(_mesh.rounded_box([-0.09, -0.1, zc], [0.09, 0.08, seat_bottom + 0.01], 0.008, 8))
    return parts


def pedestal(c):
    R = min(c["pedestal_r"], 0.5 * min(c["W"], c["D"]) + 0.02)
    seat_bottom = c["hs"] - c["ts"]
    zz = np.linspace(0.0, 1.0, 12)
    r = R * (1.0 - zz) ** 2.5 + c["column_r"] * zz
    z = 0.015 + 0.12 * zz
    prof = _revolve.under_curve(np.concatenate([[R], r]), np.concatenate([[0.0], z]))
    prof = _revolve.round_convex(prof, 0.006)
    base = _revolve.revolve(prof, 48)
    col = _mesh.frustum([0, 0, 0.1], [0, 0, seat_bottom + 0.01], c["column_r"], 1.6 * c["column_r"], 20)
    return [base, col]


def inside_x(c, y, margin):
    """Largest |x| still inside the seat outline (shrunk by `margin`) at depth y (0 if none)."""
    poly = seat_outline(c)(margin)
    q = np.roll(poly, -1, axis=0)
    lo, hi = np.minimum(poly[:, 1], q[:, 1]), np.maximum(poly[:, 1], q[:, 1])
    cross = (lo <= y) & (y <= hi) & (hi > lo)
    if not cross.any():
        return 0.0
    t = (y - poly[cross, 1]) / (q[cross, 1] - poly[cross, 1])
    return float(np.max(np.abs(poly[cross, 0] + t * (q[cross, 0] - poly[cross, 0]))))


def rear_y(c, x):
    """y of the seat's rear edge at lateral position x."""
    a, b = c["W"] / 2, c["D"] / 2
    if c["seat_shape"] == "round":
        return -b * float(np.sqrt(max(1.0 - (x / a) ** 2, 0.0)))
    return -b


def back_parts(c, leg_tops=None, leg_top_z=None):
    """Back (and back posts), built upright, bent around the sitter, then reclined about the seat's rear."""
    hs, hb, W, D = c["hs"], c["hb"], c["W"], c["D"]
    round_seat = c["seat_shape"] == "round"
    bw = W * c["back_w"] / 2
    if c["seat_shape"] == "trapezoid":
        bw = min(bw, W / 2 * (1 - 0.8 * c["taper"]))
    if round_seat:
        bw = min(bw, 0.75 * W / 2)
    t = c["back_t"]
    y_rear = rear_y(c, 0.0)
    y0 = y_rear + 0.5 * t + 0.005  # the back's mid-plane, at the seat's rear
    if not round_seat:  # posts stand on the seat, clear of its rounded rear corners
        margin = c["post"] + 0.004
        y_in = max(y0, -(D / 2 - margin) + 0.002)
        bw = max(min(bw, inside_x(c, y_in, margin) + c["post"]), 0.1)
    curve = c["back_curve"]
    if round_seat:  # follow the seat's rim
        curve = max(curve, (rear_y(c, bw) - y_rear) / bw**2)
    z0 = hs - 0.5 * c["ts"] + c["back_gap"]
    z1 = hs + hb
    pivot = np.array([0.0, y0, hs])
    R = rot_x(-c["recline"])  # the top moves to −y

    def bend(p):
        p = np.array(p, dtype=np.float64)
        p[..., 1] += curve * p[..., 0] ** 2
        return p

    def place(p):
        return pivot + (bend(p) - pivot) @ R.T

    upright = []  # parts in the upright, unbent frame
    world = []  # parts already in place
    style = c["back"]
    posts = style in ("slats_v", "slats_h", "frame") or (c["posts_from_legs"] and leg_tops is not None)
    pr = c["post"]
    sq = 6.0 if c["leg_square"] else 2.0
    if posts:
        for x in (bw - pr, -(bw - pr)):
            top = place([x, y0, z1 - 0.004])
            if c["posts_from_legs"] and leg_tops is not None:
                lt = leg_tops[2] if x < 0 else leg_tops[3]
                bottom = np.array([lt[0], lt[1], leg_top_z])
                mid = place([x, y0, hs + 0.02])
                over = (mid - bottom) / np.linalg.norm(mid - bottom) * 0.02  # overlap into the post
                world.append(bar(bottom, mid + over, c["leg_r"], pr, squareness=sq, segments=12))
                world.append(bar(mid, top, pr, squareness=sq, segments=12))
            else:
                world.append(bar(place([x, y0, hs - 0.5 * c["ts"]]), top, pr, segments=12))
    if style in ("solid", "open_panel"):
        h_panel = z1 - z0
        if style == "open_panel":  # a panel high on two posts
            h_panel = (z1 - z0) * 0.55
            if not posts:
                for x in (0.6 * bw, -0.6 * bw):
                    p0, p1 = place([x, y0, hs - 0.5 * c["ts"]]), place([x, y0, z1 - 0.5 * h_panel])
                    world.append(bar(p0, p1, pr))
        a, b = bw, 0.5 * h_panel
        rc = min(c["back_rc"], 0.9 * min(a, b))
        local = rounded_slab(lambda d: rounded_rect(a - d, b - d, rc - d), -0.5 * t, 0.5 * t, 0.4 * t)
        zc = z1 - b
        # local (x, y, z) → world (x, height, depth)
        upright.append(local.transform(frame_matrix([1, 0, 0], [0, 0, 1], [0, -1, 0], [0, y0, zc])))
        if c["base"] == "swivel" or (not posts and c["back_gap"] > 0):  # a spine from under the seat
            sb = hs - c["ts"]
            end = place([0.0, y0, zc - 0.4 * b])
            ctrl = np.array([[-0.05, sb + 0.012], [y0 - 0.015, sb + 0.012], [end[1], end[2]]])
            path = _mesh.resample_polyline(_revolve.fillet_polyline(ctrl, [0.05], arc_points=10), 32)
            pts = np.stack([np.zeros(len(path)), path[:, 0], path[:, 1]], 1)
            world.append(_mesh.tube(pts, 0.011, 0.03, segments=12, binormal=(1.0, 0.0, 0.0), squareness=4.0))
    else:  # slatted backs: top rail, bottom rail, slats
        rail_h = max(0.03, 2.0 * c["slat"]) if style != "frame" else c["rail_h"]
        x_in = bw - pr
        upright.append(rail(x_in, y0, 0.4 * t, z1 - rail_h, z1, 0.004))
        zb = z0 + 0.06
        if style == "frame":  # a deep top rail and one cross slat on two posts
            zm = zb + 0.3 * (z1 - rail_h - zb)
            upright.append(rail(x_in, y0, 0.3 * t, zm - c["slat"], zm + c["slat"], 0.003))
        if style == "slats_v":
            upright.append(rail(x_in, y0, 0.35 * t, zb - 0.02, zb + 0.01, 0.004))
        n = c["n_slats"]
        if style == "slats_v":
            for x in np.linspace(-x_in, x_in, n + 2)[1:-1]:
                upright.append(bar([x, y0, zb], [x, y0, z1 - 0.5 * rail_h], c["slat"], segments=10))
        elif style == "slats_h":
            for z in np.linspace(zb, z1 - rail_h, n + 1)[:-1]:
                upright.append(rail(x_in, y0, 0.3 * t, z - c["slat"], z + c["slat"], 0.003))
    if curve > 0:  # bend each part (refined first, so its faces can curve), then recline
        upright = [p.refine_to_length(0.025).warp_batch(bend) for p in upright]
    world += [p.transform(np.column_stack([R, pivot - R @ pivot])) for p in upright]
    return world


def arm_parts(c):
    hs, W, D = c["hs"], c["W"], c["D"]
    za = hs + c["arm_h"]
    aw = c["arm_w"]
    x = W / 2 - 0.5 * aw + c["arm_out"]
    y_back = rear_y(c, x) + 0.01 if c["seat_shape"] != "round" else -0.55 * D / 2
    y_front = D / 2 - c["arm_front"] if c["seat_shape"] != "round" else 0.6 * D / 2
    parts = []
    post = c["arm_post"]
    yp = y_front - 0.05
    yq = -0.02 if c["base"] == "swivel" else y_back + 0.04
    for s in (1.0, -1.0):
        pad = _mesh.rounded_box([s * x - aw / 2, y_back - 0.02, za - 0.025], [s * x + aw / 2, y_front, za], 0.01, 8)
        parts.append(pad)
        for y, rr in ((yp, post), (yq, 0.8 * post)):
            x_post = s * min(x, inside_x(c, y, 0.02))
            parts.append(bar([x_post, y, hs - 0.5 * c["ts"]], [s * x, y, za - 0.01], rr, segments=12))
    return parts


def chair(rng):
    """A random chair as a manifold3d Manifold (see :func:`efem_np.shapes.generate`)."""
    c = sample(rng)
    parts = [seat(c)]
    leg_tops, leg_top_z = None, None
    if c["base"] == "legs":
        legs, leg_tops, leg_top_z = four_legs(c)
        parts += legs
    elif c["base"] == "sled":
        parts += sled(c)
    elif c["base"] == "swivel":
        parts += swivel(c)
    else:
        parts += pedestal(c)
    parts += back_parts(c, leg_tops, leg_top_z)
    if c["arms"]:
        parts += arm_parts(c)
    # split long edges (flat faces stay flat) for an even vertex density
    return _mesh.union(parts).refine_to_length(0.1)
