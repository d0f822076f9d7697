"""Bowls, bottles, cans and jars: solids of revolution from sampled (r, z) profiles.

Bowls and flower pots are hollow (wall + cavity, open at the top), bottles, cans and closed jars
are solid (their outside is what a depth camera sees). Non-round bottles are round ones warped
radially into an ellipse or a rounded rectangle.
"""

from __future__ import annotations

import numpy as np

from . import _revolve as rv


def _extend(r, z, length=0.05):
    """The curve continued along its last segment's direction by `length` (for cavity sources)."""
    d = np.array([r[-1] - r[-2], z[-1] - z[-2]])
    d /= np.linalg.norm(d)
    if d[1] < 0.3:  # keep it rising
        d = np.array([d[0], 0.3])
        d /= np.linalg.norm(d)
    return np.append(r, r[-1] + length * d[0]), np.append(z, z[-1] + length * d[1])


# --------------------------------------------------------------------------------------- bowl
def bowl(rng, *, segments=72):
    """A random bowl (hollow, open top) as a manifold3d Manifold."""
    R = rng.uniform(0.05, 0.125)  # rim outer radius
    H = 2.0 * R * rng.uniform(0.22, 0.6)
    Rb = R * rng.uniform(0.3, 0.62)  # where the wall leaves the flat bottom
    p = rng.uniform(1.0, 3.0)  # 1: conical, 2: elliptic, 3: boxy
    wall = rng.uniform(0.0025, 0.007) * (0.7 + 0.6 * R / 0.1)
    foot = rng.random() < 0.55
    hf = rng.uniform(0.003, 0.011) if foot else 0.0
    wf = rng.uniform(0.003, 0.008)
    Rf = Rb * rng.uniform(0.75, 1.0)
    rim = ("plain", "rolled", "flared", "flange")[rng.choice(4, p=[0.5, 0.2, 0.18, 0.12])]
    flare = rng.uniform(0.003, 0.012)
    flange = rng.uniform(0.006, 0.02)
    bottom = wall * rng.uniform(1.0, 2.0)
    corner = rng.uniform(0.001, 0.006)
    inner_fillet = rng.uniform(0.004, 0.02)

    phi = np.linspace(0.0, np.pi / 2, 36)
    e = 2.0 / p
    r = Rb + (R - Rb) * np.sin(phi) ** e
    z = hf + (H - hf) * (1.0 - np.cos(phi) ** e)
    if rim == "flared":
        r = r + flare * rv.smoothstep((phi / (np.pi / 2) - 0.75) / 0.25) ** 2
    outer = rv.under_curve(r, z)
    outer = rv.round_convex(outer, min(corner, 0.3 * Rb))
    if foot:
        ring = rv.band(max(Rf - wf, 0.2 * Rb), Rf, 0.0, hf + 0.002)
        outer = outer + rv.round_convex(ring, 0.3 * wf)
        outer = rv.round_concave(outer, 0.3 * hf)
    re, ze = _extend(r, z)
    wall_cs, _ = rv.hollow(
        outer,
        rv.under_curve(re, ze),
        wall=wall,
        bottom=hf + bottom,
        inner_fillet=inner_fillet,
        rim_round=0.42 * wall,
    )
    if rim in ("rolled", "flange"):  # placed on the rounded rim's highest point
        xr, zr = rv.top_point(wall_cs)
        if rim == "rolled":
            wall_cs = wall_cs + rv.disc(xr + 0.15 * wall, zr - 0.6 * wall, 0.75 * wall)
            wall_cs = rv.round_concave(wall_cs, 0.5 * wall)
        else:
            wall_cs = wall_cs + rv.band(xr - 0.5 * wall, xr + flange, zr - 0.8 * wall, zr)
            wall_cs = rv.round_convex(rv.round_concave(wall_cs, 0.6 * wall), 0.3 * wall)
    return rv.revolve(wall_cs, segments)


# ------------------------------------------------------------------------------------- bottle
def bottle(rng, *, segments=64):
    """A random closed bottle (round, elliptic or rounded-rectangle body) as a Manifold."""
    H = rng.uniform(0.15, 0.32)
    D = float(np.clip(H / rng.uniform(2.0, 4.8), 0.045, 0.11))
    Rb = D / 2.0
    nonround = rng.random() < 0.3
    ratio = rng.uniform(0.5, 0.8) if nonround else 1.0
    square = rng.uniform(2.0, 4.5) if nonround else 2.0
    Rn = float(np.clip(Rb * rng.uniform(0.3, 0.55), 0.009, 0.022))
    if nonround:
        Rn = min(Rn, 0.9 * ratio * Rb)
    cap = rng.random() < 0.75
    cap_style = ("screw", "sport", "flip", "dome")[rng.choice(4, p=[0.5, 0.2, 0.15, 0.15])]
    h_cap = rng.uniform(0.012, 0.03) if cap else 0.0
    shoulder_style = ("round", "cone", "ogive", "step")[rng.choice(4, p=[0.35, 0.2, 0.3, 0.15])]
    h_neck = rng.uniform(0.008, 0.07) if shoulder_style != "step" else rng.uniform(0.006, 0.02)
    h_rest = H - h_cap - h_neck
    frac = {"round": (0.12, 0.3), "cone": (0.12, 0.3), "ogive": (0.18, 0.42), "step": (0.05, 0.12)}
    frac = frac[shoulder_style]
    h_sh = h_rest * rng.uniform(*frac)
    h_body = h_rest - h_sh
    waist = rng.uniform(0.03, 0.1) if rng.random() < 0.25 else 0.0
    waist_z = rng.uniform(0.4, 0.7)
    n_ribs = int(rng.integers(1, 6)) if rng.random() < 0.3 else 0
    rib_depth = rng.uniform(0.0006, 0.0015)
    bulge = rng.uniform(-0.06, 0.08) if rng.random() < 0.3 else 0.0
    corner = rng.uniform(0.002, 0.012)
    lip = rng.random() < 0.5
    punt = rng.uniform(0.002, 0.01) if rng.random() < 0.35 else 0.0
    neck_taper = rng.uniform(0.0, 0.25)

    z = np.linspace(0.0, h_body + h_sh + h_neck, 120)
    r = np.full_like(z, Rb)
    tb = z / h_body
    body = z <= h_body
    r[body] *= 1.0 + bulge * np.sin(np.pi * tb[body]) - waist * np.exp(-(((tb[body] - waist_z) / 0.12) ** 2))
    for i in range(n_ribs):
        zr = h_body * (0.2 + 0.6 * (i + 0.5) / n_ribs)
        r -= rib_depth * np.exp(-(((z - zr) / 0.0015) ** 2))
    u = np.clip((z - h_body) / h_sh, 0.0, 1.0)
    if shoulder_style == "round":
        prof = np.sqrt(np.clip(1.0 - u**2, 0.0, 1.0))
    elif shoulder_style == "cone":
        prof = 1.0 - rv.smoothstep(u) * 0.3 - 0.7 * u
    elif shoulder_style == "ogive":
        prof = 1.0 - rv.smoothstep(u)
    else:  # flat shoulder with a rounded edge
        prof = np.sqrt(np.clip(1.0 - u**4, 0.0, 1.0))
    sh = z > h_body
    r_body_top = r[np.searchsorted(z, h_body) - 1]
    r[sh] = Rn + (r_body_top - Rn) * prof[sh]
    neck = z > h_body + h_sh
    un = (z[neck] - h_body - h_sh) / max(h_neck, 1e-9)
    r[neck] = Rn * (1.0 + neck_taper * (1.0 - un) ** 2 * 0.5)
    outer = rv.under_curve(r, z)
    outer = rv.round_convex(outer, min(corner, 0.5 * Rn))  # never erode the neck
    top = h_body + h_sh + h_neck
    if punt:
        outer = outer - rv.slab(Rb * 0.7, -1.0, punt)
        outer = rv.round_convex(rv.round_concave(outer, 0.004), 0.002)
    if lip:  # support ring below the finish
        zl = top - rng.uniform(0.3, 0.9) * h_neck if h_neck > 0.012 else top - 0.6 * h_neck
        ring = rv.band(0.0, Rn + rng.uniform(0.0015, 0.0035), zl - 0.0012, zl + 0.0012)
        outer = outer + rv.round_convex(ring, 0.0008)
    if cap:
        Rc = Rn + rng.uniform(0.0008, 0.004)
        zc0 = top - min(0.7 * h_neck, 0.6 * h_cap)
        capcs = rv.slab(Rc, zc0, top + h_cap)
        if cap_style == "sport":
            capcs = rv.slab(Rc, zc0, top + 0.55 * h_cap) + rv.slab(Rc * rng.uniform(0.4, 0.7), zc0, top + h_cap)
        elif cap_style == "flip":
            capcs = capcs + rv.slab(Rc * 1.08, top + 0.6 * h_cap, top + h_cap)
        elif cap_style == "dome":
            zz = np.linspace(0, 1, 16)
            capcs = capcs ^ rv.under_curve(Rc * np.sqrt(1.0 - 0.7 * zz**2), zc0 + (top + h_cap - zc0) * zz)
        outer = outer + rv.round_convex(capcs, min(0.0015, 0.3 * h_cap))
    outer = rv.round_concave(outer, 0.0008)
    solid = rv.revolve(outer, 84 if nonround else segments)
    if nonround:
        # each ring of radius r becomes a superellipse with semi-axes (r, Rn + (r − Rn)·q) and an
        # exponent relaxing to 2 as r → Rn: a rounded-rectangle body narrowing monotonically through
        # the shoulder into the round neck; the cap and neck rings (above the shoulder) stay round
        z_neck = h_body + h_sh
        q = (ratio * Rb - Rn) / (Rb - Rn)

        def warp(v):
            v = np.asarray(v, dtype=np.float64)
            rr = np.hypot(v[:, 0], v[:, 1])
            theta = np.arctan2(v[:, 1], v[:, 0])
            excess = np.clip((rr - Rn) / (Rb - Rn), 0.0, None)
            a = np.maximum(rr, 1e-9)
            b = Rn + (rr - Rn) * q
            p = 2.0 + (square - 2.0) * np.clip(excess, 0.0, 1.0)
            target = rv.superellipse_radius(theta, a, np.maximum(b, 1e-9), p)
            w = (1.0 - rv.smoothstep((v[:, 2] - z_neck + 0.001) / 0.003)) * (rr > Rn)
            f = 1.0 + w * (target / a - 1.0)
            out = v.copy()
            out[:, :2] *= f[:, None]
            return out

        solid = solid.warp_batch(warp)
    return solid


# ---------------------------------------------------------------------------------------- can
def can(rng, *, segments=72):
    """A random closed can (tuna, food, soda, tall) with rims and beads as a Manifold."""
    kind = ("tuna", "food", "soda", "tall")[rng.choice(4, p=[0.2, 0.45, 0.2, 0.15])]
    if kind == "tuna":
        H, R = rng.uniform(0.03, 0.05), rng.uniform(0.033, 0.05)
    elif kind == "food":
        H = rng.uniform(0.07, 0.15)
        R = rng.uniform(0.028, 0.056)
    elif kind == "soda":
        H, R = rng.uniform(0.09, 0.16), rng.uniform(0.026, 0.034)
    else:
        H, R = rng.uniform(0.12, 0.15), rng.uniform(0.025, 0.032)
    rim_r = rng.uniform(0.0009, 0.0018)
    rim_w = rng.uniform(0.002, 0.004)
    recess = rng.uniform(0.0015, 0.005)
    n_beads = int(rng.integers(0, 9)) if kind == "food" else int(rng.integers(0, 3))
    bead = rng.uniform(0.0004, 0.0011)

    z = np.linspace(0.0, H, 160)
    r = np.full_like(z, R)
    if n_beads:
        zs = np.linspace(0.22, 0.78, n_beads) * H if n_beads > 1 else np.array([0.5 * H])
        for zb in zs:
            r -= bead * np.exp(-(((z - zb) / 0.0018) ** 2))
    if kind == "soda":  # necked top and tapered bottom
        neck_h = rng.uniform(0.01, 0.018)
        r *= 1.0 - 0.2 * rv.smoothstep((z - (H - neck_h)) / neck_h)
        base_h = rng.uniform(0.006, 0.012)
        r *= 1.0 - 0.22 * rv.smoothstep((base_h - z) / base_h)
    else:  # double seams sit a little inside the rims
        r -= 0.0006 * (rv.smoothstep((0.006 - z) / 0.004) + rv.smoothstep((z - (H - 0.006)) / 0.004))
    outer = rv.under_curve(r, z)
    r_top, r_bot = float(r[-1]), float(r[0])
    outer = outer - rv.slab(r_top - rim_w, H - recess, H + 1.0)
    if kind == "soda":
        dome = rng.uniform(0.004, 0.01)
        rd = r_bot - rim_w  # a domed (concave) bottom inside the standing ring
        outer = outer - rv.under_curve(np.array([rd, 0.6 * rd, 0.0]), np.array([-1.0, 0.6 * dome, dome]))
    else:
        outer = outer - rv.slab(r_bot - rim_w, -1.0, min(recess, 0.3 * H) * 0.6)
        outer = outer + rv.disc(r_bot - 0.2 * rim_r, rim_r, rim_r)
    outer = outer + rv.disc(r_top - 0.2 * rim_r, H - rim_r, rim_r)
    outer = rv.round_concave(outer, 0.0006)
    outer = rv.round_convex(outer, 0.0005)
    return rv.revolve(outer, segments)


# ---------------------------------------------------------------------------------------- jar
def jar(rng, *, segments=72):
    """A random jar: closed wide-mouth body with a lid, or an open flower pot."""
    if rng.random() < 0.3:
        return flower_pot(rng, segments=segments)
    D = rng.uniform(0.045, 0.12)
    H = float(np.clip(D * rng.uniform(0.8, 2.2), 0.06, 0.2))
    R = D / 2.0
    Rn = R * rng.uniform(0.72, 0.95)
    h_lid = H * rng.uniform(0.1, 0.22)
    h_neck = rng.uniform(0.004, 0.012)
    h_body = H - h_lid - h_neck * 0.5
    shoulder = rng.uniform(0.08, 0.35) * R
    style = ("straight", "barrel", "taper", "square")[rng.choice(4, p=[0.45, 0.2, 0.2, 0.15])]
    k = rng.uniform(0.03, 0.1)
    corner = rng.uniform(0.002, 0.01)

    z = np.linspace(0.0, h_body, 60)
    t = z / h_body
    if style == "barrel":
        r = R * (1.0 + k * (np.sin(np.pi * t) - 0.5))
    elif style == "taper":
        r = R * (1.0 - k * (1.0 - t))
    else:
        r = np.full_like(z, R)
    # shoulder: round the top outer corner down to the neck
    zs = h_body - shoulder
    u = np.clip((z - zs) / shoulder, 0.0, 1.0)
    r = Rn + (r - Rn) * np.sqrt(np.clip(1.0 - u**2, 0.0, 1.0))
    r[-1] = Rn
    outer = rv.under_curve(r, z) + rv.slab(Rn, 0.5 * h_body, h_body + h_neck)
    outer = rv.round_convex(outer, corner)
    Rl = Rn + rng.uniform(0.001, 0.004)
    lid = rv.slab(Rl, H - h_lid, H)
    lid_round = rng.uniform(0.001, 0.004)
    lid = rv.round_convex(lid, min(lid_round, 0.3 * h_lid))
    n_grooves = int(rng.integers(0, 4))
    for i in range(n_grooves):
        zg = H - h_lid * (0.25 + 0.5 * (i + 0.5) / n_grooves)
        lid = lid - rv.band(Rl - 0.0006, Rl + 1.0, zg - 0.0005, zg + 0.0005)
    outer = rv.round_concave(outer + lid, 0.0008)
    solid = rv.revolve(outer, 96 if style == "square" else segments)
    if style == "square":
        ratio, square = rng.uniform(0.85, 1.0), rng.uniform(3.0, 5.0)
        z0, z1 = h_body - shoulder, h_body - 0.2 * shoulder
        corner_r = rv.superellipse_radius(np.pi / 4, 1.0, ratio, square)  # the corners keep radius R

        def factor(theta, zz):
            g = rv.superellipse_radius(theta, 1.0, ratio, square) / corner_r
            w = 1.0 - rv.smoothstep((zz - z0) / max(z1 - z0, 1e-6))
            return 1.0 + w * (g - 1.0)

        solid = rv.radial_warp(solid, factor)
    return solid


def flower_pot(rng, *, segments=72):
    """An open, tapered flower pot with a rim collar and an optional drain hole."""
    H = rng.uniform(0.06, 0.2)
    Rt = min(H * rng.uniform(0.45, 0.65), 0.1)
    Rb = Rt * rng.uniform(0.6, 0.85)
    wall = rng.uniform(0.003, 0.008)
    collar_h = H * rng.uniform(0.1, 0.25)
    collar_out = rng.uniform(0.003, 0.01)
    z = np.array([0.0, H])
    r = np.array([Rb, Rt])
    outer = rv.under_curve(r, z)
    if rng.random() < 0.8:
        outer = outer + rv.band(Rt - 0.01, Rt + collar_out, H - collar_h, H)
        outer = rv.round_concave(outer, 0.3 * collar_out)
    outer = rv.round_convex(outer, rng.uniform(0.001, 0.005))
    re, ze = _extend(r, z)
    wall_cs, _ = rv.hollow(
        outer,
        rv.under_curve(re, ze),
        wall=wall,
        bottom=wall * rng.uniform(1.0, 1.8),
        inner_fillet=rng.uniform(0.002, 0.01),
        rim_round=0.42 * wall,
    )
    if rng.random() < 0.5:
        wall_cs = wall_cs - rv.slab(rng.uniform(0.004, 0.01), -1.0, 0.05)
        wall_cs = rv.round_convex(wall_cs, 0.3 * wall)
    return rv.revolve(wall_cs, segments)
