"""Mugs: a hollow revolved body with a real wall, rim and bottom, plus a C, D, ear or ring handle.

Canonical frame: the handle points along +x (the body axis is then off the origin, because the
frame centres the xy bounding box of the whole mug), the opening faces +z.
"""

from __future__ import annotations

import numpy as np

from . import _mesh, _revolve

BODY_STYLES = ("straight", "taper_out", "taper_in", "barrel", "bell", "waist", "tulip")
HANDLE_STYLES = ("C", "D", "ear", "ring")


def body_radius(style, t, r_mid, k, p):
    """Outer radius of a mug body at heights t = z / H in [0, 1]."""
    t = np.asarray(t, dtype=np.float64)
    if style == "straight":
        return np.full_like(t, r_mid)
    if style == "taper_out":  # wider at the top
        return r_mid * (1.0 + k * (2.0 * t - 1.0))
    if style == "taper_in":  # narrower at the top
        return r_mid * (1.0 - k * (2.0 * t - 1.0))
    if style == "barrel":
        return r_mid * (1.0 + k * (np.sin(np.pi * t) - 0.5))
    if style == "bell":  # flared foot
        return r_mid * (1.0 - k + 2.0 * k * (1.0 - t) ** p)
    if style == "waist":
        return r_mid * (1.0 + 0.5 * k - k * np.sin(np.pi * t))
    if style == "tulip":  # flared mouth
        return r_mid * (1.0 - k + 2.0 * k * t**p)
    raise ValueError(f"unknown body style {style!r}")


def sample_body(rng, *, height=None, diameter=None):
    """Random body parameters (a dict); `height`/`diameter` override the sampled ones."""
    H = float(height) if height is not None else rng.uniform(0.07, 0.13)
    if rng.random() < 0.12:  # wide cups
        aspect, d_max = rng.uniform(1.15, 1.6), 0.16
    else:
        aspect, d_max = rng.triangular(0.6, 0.85, 1.25), 0.12
    D = float(diameter) if diameter is not None else float(np.clip(H * aspect, 0.055, d_max))
    style = BODY_STYLES[rng.choice(len(BODY_STYLES), p=[0.28, 0.22, 0.12, 0.12, 0.08, 0.08, 0.10])]
    k = {"straight": 0.0, "taper_out": rng.uniform(0.04, 0.17), "taper_in": rng.uniform(0.04, 0.14),
         "barrel": rng.uniform(0.05, 0.14), "bell": rng.uniform(0.05, 0.14), "waist": rng.uniform(0.04, 0.10),
         "tulip": rng.uniform(0.05, 0.14)}[style]
    b = dict(
        H=H,
        r_mid=D / 2.0,
        style=style,
        k=k,
        p=rng.uniform(1.6, 3.5),
        wall=rng.uniform(0.0025, 0.0055),
        bottom=rng.uniform(0.005, 0.012),
        corner=rng.uniform(0.001, 0.008),
        inner_fillet=rng.uniform(0.002, 0.012),
        lip=rng.uniform(0.0005, 0.003) if rng.random() < 0.3 else 0.0,
        foot=rng.random() < 0.4,
        foot_h=rng.uniform(0.002, 0.006),
        foot_inset=rng.uniform(0.0015, 0.005),
        recess=rng.uniform(0.001, 0.0025) if rng.random() < 0.5 else 0.0,
        sides=int(rng.choice([6, 8, 12])) if rng.random() < 0.07 else 0,
    )
    widest = 2.0 * float(np.max(body_radius(style, np.linspace(0, 1, 33), D / 2.0, k, b["p"]))) + 2.0 * b["lip"]
    if diameter is None and widest > d_max:  # the widest point, not the mean, stays within range
        b["r_mid"] *= d_max / widest
    if b["foot"]:  # the base plate above the foot step must stay thicker than the wall
        b["bottom"] = max(b["bottom"], b["foot_h"] + 1.1 * b["wall"])
    return b


def body_profiles(b, n=28):
    """(wall profile, cavity profile, outer radius function of z) of a mug body."""
    H = b["H"]
    t = np.linspace(0.0, 1.0, n)

    def R(z):
        tt = np.clip(np.asarray(z, dtype=np.float64) / H, 0.0, 1.0)
        r = body_radius(b["style"], tt, b["r_mid"], b["k"], b["p"])
        if b["lip"]:
            r = r + b["lip"] * _revolve.smoothstep((tt - 0.85) / 0.15)
        return r

    z = t * H
    r = R(z)
    outer = _revolve.under_curve(r, z)
    z_ext = np.concatenate([z, [H + 0.05]])
    r_ext = np.concatenate([r, [r[-1]]])
    source = _revolve.under_curve(r_ext, z_ext)
    r0 = float(r[0])
    if b["foot"]:
        outer = outer - _revolve.band(r0 - b["foot_inset"], 1.0, -1.0, b["foot_h"])
        r0 -= b["foot_inset"]
    outer = _revolve.round_convex(outer, b["corner"])
    recess = min(b["recess"], b["bottom"] - 1.1 * b["wall"])
    if recess > 0:
        rr = r0 - b["corner"] - _recess_margin(b)
        if rr > 0.01:
            outer = outer - _revolve.slab(rr, -1.0, recess)
    wall, cav = _revolve.hollow(
        outer,
        source,
        wall=b["wall"],
        bottom=b["bottom"],
        inner_fillet=b["inner_fillet"],
        rim_round=0.42 * b["wall"],
    )
    return wall, cav, R


def _recess_margin(b):
    """Width of the standing ring left outside the bottom recess."""
    return 0.003 + 0.5 * b["foot_inset"]


def sample_handle(rng, b):
    """Random handle parameters (a dict) for body parameters `b`."""
    H = b["H"]
    style = HANDLE_STYLES[rng.choice(len(HANDLE_STYLES), p=[0.36, 0.36, 0.16, 0.12])]
    hn = rng.uniform(0.0025, 0.0058)  # half thickness in the handle's plane
    hb = float(np.clip(hn * rng.uniform(0.9, 2.3), 0.003, 0.011))  # half width across
    span = rng.uniform(0.45, 0.8) * H
    z_c = rng.uniform(0.45, 0.6) * H
    z_u = min(z_c + span / 2, H - hn - 0.004)
    z_l = max(z_u - span, 0.12 * H + hn)
    return dict(
        style=style,
        hn=hn,
        hb=hb,
        squareness=2.0 if rng.random() < 0.6 else rng.uniform(2.5, 4.0),
        taper=rng.uniform(-0.35, 0.35),
        z_u=z_u,
        z_l=z_l,
        reach=rng.uniform(0.014, 0.034) + 2.0 * hn,
        p=rng.uniform(2.0, 2.6),
        corner_top=rng.uniform(0.3, 1.0),
        corner_bot=rng.uniform(0.3, 1.0),
        top_rise=rng.uniform(-0.1, 0.35),
        bot_out=rng.uniform(-0.2, 0.4),
        ring_r=rng.uniform(0.16, 0.3) * H + hn,
        ring_z=rng.uniform(0.5, 0.66) * H,
    )


def handle_path(h, b, R):
    """(M, 3) centre line of the handle in the xz plane (x = radial, outward); closed flag."""
    wall = b["wall"]
    if h["style"] == "ring":
        rr = min(h["ring_r"], 0.5 * (b["H"] - 2.0 * h["hn"] - 0.006) - 0.01)
        zc = min(max(h["ring_z"], rr + h["hn"] + 0.12 * b["H"]), b["H"] - rr - h["hn"] - 0.003)
        xc = float(R(zc)) + rr - h["hn"] - 0.5 * wall
        a = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
        pts = np.stack([xc + rr * np.cos(a), np.zeros_like(a), zc + rr * np.sin(a)], 1)
        return pts, True
    z_u, z_l = h["z_u"], h["z_l"]
    r_u, r_l = float(R(z_u)), float(R(z_l))
    inner = 2.0 * wall + 0.004  # ends reach into the cavity; the cavity trims them
    L = h["reach"]
    if h["style"] == "C":
        zc, bz = 0.5 * (z_u + z_l), 0.5 * (z_u - z_l)
        th = np.linspace(-np.pi / 2, np.pi / 2, 49)
        e = 2.0 / h["p"]
        c, s = np.abs(np.cos(th)) ** e, np.sign(th) * np.abs(np.sin(th)) ** e
        base = r_l + (r_u - r_l) * 0.5 * (1.0 + s)
        x = base - inner + (L + inner) * c
        z = zc + bz * s
        pts2 = np.stack([x, z], 1)
    else:
        span = z_u - z_l
        top = np.array([r_u + L * (1.0 + 0.2 * h["top_rise"]), z_u + h["top_rise"] * 0.3 * span])
        bot = np.array([r_l + L * (1.0 + h["bot_out"]), z_l])
        if h["style"] == "ear":  # outer side sloping outwards towards the bottom, low top corner
            top = np.array([r_u + L * 0.8, z_u - 0.05 * span])
            bot = np.array([r_l + L * 1.25, z_l + 0.1 * span])
        ctrl = np.array([[r_u - inner, z_u], top, bot, [r_l, z_l], [r_l - inner, z_l]])
        cap = 0.5 * min(L, span)
        radii = [h["corner_top"] * cap, h["corner_bot"] * cap, 0.3 * cap]
        radii = np.maximum(radii, 1.6 * h["hn"])
        pts2 = _revolve.fillet_polyline(ctrl, radii, arc_points=14)
        pts2 = _mesh.resample_polyline(pts2, 56)
    pts = np.stack([pts2[:, 0], np.zeros(len(pts2)), pts2[:, 1]], 1)
    return pts, False


def handle_solid(h, b, R, trim):
    """The handle as a closed tube, minus `trim` (the cavity grown half-way into the wall)."""
    pts, closed = handle_path(h, b, R)
    if closed:  # periodic: thickest (or thinnest) at the outermost point
        scale = 1.0 + 0.5 * h["taper"] * np.cos(np.linspace(0.0, 2.0 * np.pi, len(pts), endpoint=False))
    else:  # top to bottom
        scale = 1.0 + h["taper"] * np.linspace(-0.5, 0.5, len(pts))
    # the tube's inner side must not fold over: keep its in-plane half size below the centre
    # line's smallest turning radius
    turn = _mesh.min_turn_radius(pts[:, [0, 2]], closed=closed)
    hn = min(h["hn"], turn / (1.2 * scale.max()))
    tube = _mesh.tube(pts, hn * scale, h["hb"] * scale, closed=closed, segments=16, squareness=h["squareness"])
    return tube - trim


def mug(rng, *, segments=72):
    """A random mug as a manifold3d Manifold (see :func:`efem_np.shapes.generate`)."""
    b = sample_body(rng)
    h = sample_handle(rng, b)
    wall, cavity, R = body_profiles(b)
    sides = b["sides"]
    grown = _revolve.offset(cavity, 0.5 * b["wall"])
    if sides:  # a faceted mug, turned so that a flat face meets the handle
        turn = [0.0, 0.0, 180.0 / sides]
        body = _revolve.revolve(wall, sides).rotate(turn)
        trim = _revolve.revolve(grown, sides).rotate(turn)
        flat = np.cos(np.pi / sides)

        def R_handle(z):
            return R(z) * flat
    else:
        body = _revolve.revolve(wall, segments)
        trim = _revolve.revolve(grown, segments)
        R_handle = R
    return _mesh.union([body, handle_solid(h, b, R_handle, trim)])
