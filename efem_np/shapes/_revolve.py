"""2-D profiles in the (r, z) half-plane and their solids of revolution about the z axis.

A profile is a manifold3d ``CrossSection`` in coordinates (x = r, y = z), kept mirror-symmetric
about the axis (x → −x) so that offsets and roundings never see the axis as an edge; only its
r ≥ 0 half is revolved. A closed profile revolved about z is watertight by construction; hollow
vessels are ``outer − cavity`` in 2-D before revolving, with rims and fillets rounded by
morphological opening/closing (round offsets).
"""

from __future__ import annotations

import numpy as np

from ._mesh import m3


def polygon(points):
    """A CrossSection from one closed (N, 2) polygon (either winding)."""
    M = m3()
    p = np.asarray(points, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    if 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) < 0:
        p = p[::-1]
    # Positive filling is the default of manifold3d 4 (which dropped FillRule) and must be named in 3.x.
    fill = getattr(M, "FillRule", None)
    contours = [np.ascontiguousarray(p)]
    return M.CrossSection(contours) if fill is None else M.CrossSection(contours, fill.Positive)


def under_curve(r, z):
    """The region |x| ≤ r(z) inside a curve r(z) given bottom to top (r ≥ 0), mirrored about the axis."""
    r = np.maximum(np.asarray(r, dtype=np.float64), 0.0)
    z = np.asarray(z, dtype=np.float64)
    right = np.stack([r, z], 1)
    left = np.stack([-r, z], 1)[::-1]
    return polygon(np.concatenate([right, left]))


def slab(radius, z0, z1):
    """The disc |r| ≤ radius, z0 ≤ z ≤ z1 (a rectangle across the axis)."""
    return rect(-radius, z0, radius, z1)


def band(r_in, r_out, z0, z1):
    """The annulus r_in ≤ |r| ≤ r_out, z0 ≤ z ≤ z1 (both mirrored rectangles)."""
    return rect(r_in, z0, r_out, z1) + rect(-r_out, z0, -r_in, z1)


def rect(r0, z0, r1, z1):
    """Axis-aligned rectangle [r0, r1] × [z0, z1] in the profile plane."""
    return polygon([[r0, z0], [r1, z0], [r1, z1], [r0, z1]])


def disc(r, z, radius, segments=24):
    """Circles of `radius` centred at (±r, z) in the profile plane (for beads and rolled rims)."""
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    c = polygon(np.stack([r + radius * np.cos(phi), z + radius * np.sin(phi)], 1))
    return c + c.mirror([1.0, 0.0])


def round_convex(cs, radius, segments=24):
    """Round the convex corners of `cs` by `radius` (morphological opening)."""
    if radius <= 0:
        return cs
    J = m3().JoinType.Round
    return _offset(_offset(cs, -radius, J, segments), radius, J, segments)


def round_concave(cs, radius, segments=24):
    """Fill the concave corners of `cs` with fillets of `radius` (morphological closing)."""
    if radius <= 0:
        return cs
    J = m3().JoinType.Round
    return _offset(_offset(cs, radius, J, segments), -radius, J, segments)


def offset(cs, delta, segments=24):
    """Round offset of a profile (negative shrinks)."""
    return _offset(cs, delta, m3().JoinType.Round, segments)


def _offset(cs, delta, join_type, segments):
    # Positional on purpose: the segment count is `circular_segments` in manifold3d 3.x and
    # `quality` in 4.x, the fourth parameter in both (after the miter limit, whose default is 2).
    return cs.offset(delta, join_type, 2.0, segments)


def clip_axis(cs, rmax=10.0):
    """Keep only the r ≥ 0 half of a profile (offsets can push points across the axis)."""
    lo, hi = bounds(cs)
    return cs ^ rect(0.0, lo[1] - 1.0, rmax, hi[1] + 1.0)


def bounds(cs):
    b = np.asarray(cs.bounds(), dtype=np.float64)
    return b[:2], b[2:]


def top_point(cs):
    """(r, z) of the highest vertex of the profile's r ≥ 0 half (e.g. a rim after rounding)."""
    pts = np.concatenate([np.asarray(p) for p in cs.to_polygons()])
    pts = pts[pts[:, 0] >= 0]
    i = np.argmax(pts[:, 1] + 1e-6 * pts[:, 0])
    return float(pts[i, 0]), float(pts[i, 1])


def revolve(cs, segments=64, *, simplify=4e-5):
    """Solid of revolution of profile `cs` about z, with `segments` around."""
    M = m3()
    cs = clip_axis(cs)
    if simplify:
        cs = cs.simplify(simplify)
    return M.Manifold.revolve(cs, segments)


def smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def radial_warp(manifold, factor):
    """Scale each vertex's distance from the z axis by ``factor(theta, z)`` (vectorised callable).

    Keeps the shape valid when ``factor`` is positive and smooth: every horizontal slice is scaled
    radially, a bijection of the plane. Used for elliptic and rounded-rectangle cross-sections.
    """

    def warp(v):
        v = np.asarray(v, dtype=np.float64)
        theta = np.arctan2(v[:, 1], v[:, 0])
        f = factor(theta, v[:, 2])
        out = v.copy()
        out[:, 0] *= f
        out[:, 1] *= f
        return out

    return manifold.warp_batch(warp)


def superellipse_radius(theta, a, b, p):
    """Radius of the superellipse |x/a|^p + |y/b|^p = 1 in direction `theta`."""
    c, s = np.abs(np.cos(theta)), np.abs(np.sin(theta))
    return ((c / a) ** p + (s / b) ** p) ** (-1.0 / p)


def hollow(outer, cavity_source, *, wall, bottom, inner_fillet=0.0, rim_round=0.0, segments=24):
    """Hollow a solid profile into an open vessel: its wall and its cavity.

    Parameters
    ----------
    outer : CrossSection
        The vessel's outside (feet, recesses and rounded corners included).
    cavity_source : CrossSection
        The plain outside extended above the rim; the cavity is this shrunk by `wall`, above
        z = `bottom`, so the cavity is open at the top.
    wall, bottom : float
        Wall and bottom thickness in metres.
    inner_fillet, rim_round : float
        Radius of the inside bottom fillet, and of the rounding of the rim (and of every other
        convex corner of the wall).

    Returns
    -------
    (wall_profile, cavity_profile) : tuple of CrossSection
    """
    lo, hi = bounds(cavity_source)
    cav = offset(cavity_source, -wall, segments) ^ slab(10.0, bottom, hi[1] + 1.0)
    cav = round_convex(cav, inner_fillet, segments)
    body = outer - cav
    body = round_convex(body, rim_round, segments)
    return body, cav


def fillet_polyline(ctrl, radii, arc_points=10):
    """A 2-D polyline through `ctrl` with each interior corner replaced by a tangent circular arc.

    `radii` gives one radius per interior corner; each is reduced where the neighbouring segments
    are too short for it.
    """
    c = np.asarray(ctrl, dtype=np.float64)
    out = [c[0]]
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(c) - 2,))
    for i in range(1, len(c) - 1):
        d0 = c[i] - c[i - 1]
        d1 = c[i + 1] - c[i]
        l0, l1 = np.linalg.norm(d0), np.linalg.norm(d1)
        u0, u1 = d0 / l0, d1 / l1
        turn = np.arccos(np.clip(np.dot(u0, u1), -1.0, 1.0))
        if turn < 1e-6:
            out.append(c[i])
            continue
        t = np.tan(turn / 2.0)
        r = min(radii[i - 1], 0.49 * min(l0, l1) / t)
        dist = r * t
        p0 = c[i] - u0 * dist
        p1 = c[i] + u1 * dist
        nrm0 = np.array([-u0[1], u0[0]])
        if u0[0] * u1[1] - u0[1] * u1[0] < 0:
            nrm0 = -nrm0
        centre = p0 + nrm0 * r
        a0 = np.arctan2(*(p0 - centre)[::-1])
        a1 = np.arctan2(*(p1 - centre)[::-1])
        da = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
        a = a0 + da * np.linspace(0.0, 1.0, arc_points)
        out.extend(np.stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)], 1))
    out.append(c[-1])
    return np.asarray(out)
