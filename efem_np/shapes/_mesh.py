"""Closed-solid building blocks on manifold3d, and the conversion to a framed trimesh.

Every part is built as a closed, outward-oriented manifold and parts are combined with manifold3d's
exact booleans, so every generated shape is watertight by construction. The last step,
:func:`to_trimesh`, puts the result in the evaluation frame (metres, Z up, lowest point on z = 0,
xy bounding-box centre at the origin) and orders vertices and faces canonically, so that the same
seed gives bit-identical arrays.

manifold3d is imported on first use (``pip install manifold3d``).
"""

from __future__ import annotations

import numpy as np


def m3():
    """The manifold3d module, with an error that says how to install it."""
    try:
        import manifold3d
    except ImportError as exc:  # pragma: no cover - exercised only without the dependency
        raise ImportError(
            "efem_np.shapes needs the package `manifold3d` for exact mesh booleans: "
            "install it with `pip install manifold3d`"
        ) from exc
    return manifold3d


def from_arrays(vertices, faces):
    """A Manifold from a closed triangle mesh, flipping the winding if its signed volume is negative."""
    M = m3()
    v = np.ascontiguousarray(vertices, dtype=np.float32)
    f = np.ascontiguousarray(faces, dtype=np.uint32)
    a, b, c = v[f[:, 0]].astype(np.float64), v[f[:, 1]].astype(np.float64), v[f[:, 2]].astype(np.float64)
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        f = np.ascontiguousarray(f[:, ::-1])
    out = M.Manifold(M.Mesh(vert_properties=v, tri_verts=f))
    if out.status() != M.Error.NoError:
        raise RuntimeError(f"part mesh is not a closed oriented manifold: {out.status()}")
    return out


def union(parts):
    """Exact boolean union of a list of Manifolds."""
    M = m3()
    parts = [p for p in parts if p is not None and not p.is_empty()]
    if len(parts) == 1:
        return parts[0]
    return M.Manifold.batch_boolean(parts, M.OpType.Add)


def hull(points):
    """Convex hull of (N, 3) points as a Manifold."""
    return m3().Manifold.hull_points(np.asarray(points, dtype=np.float64))


def _perp_basis(axis):
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def ring_points(centre, axis, radius, segments, *, radius2=None, squareness=2.0, basis=None):
    """(segments, 3) points of a circle / ellipse / superellipse around `centre`, normal to `axis`."""
    u, w = _perp_basis(axis) if basis is None else basis
    r2 = radius if radius2 is None else radius2
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    c, s = np.cos(phi), np.sin(phi)
    e = 2.0 / squareness
    c, s = np.sign(c) * np.abs(c) ** e, np.sign(s) * np.abs(s) ** e
    return np.asarray(centre, dtype=np.float64) + radius * c[:, None] * u + r2 * s[:, None] * w


def frustum(p0, p1, r0, r1, segments=16, *, squareness=2.0, basis=None):
    """Convex hull of two parallel circles (or superellipses): a cylinder, cone or tapered leg.

    The rings are normal to the world Z when `basis` is None and the segment is mostly vertical,
    so splayed legs keep horizontal end faces that sit flat on the floor.
    """
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    axis = p1 - p0
    if basis is None and abs(axis[2]) > 0.7 * np.linalg.norm(axis):
        ring_axis = np.array([0.0, 0.0, 1.0])
        basis = (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    else:
        ring_axis = axis
    pts = np.vstack(
        [
            ring_points(p0, ring_axis, r0, segments, squareness=squareness, basis=basis),
            ring_points(p1, ring_axis, r1, segments, squareness=squareness, basis=basis),
        ]
    )
    return hull(pts)


def rounded_box(lo, hi, radius=0.0, segments=12):
    """Axis-aligned box from corner `lo` to corner `hi` with edges rounded by `radius` (0: sharp)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    M = m3()
    if radius <= 0:
        return M.Manifold.cube(hi - lo).translate(lo)
    radius = min(radius, 0.49 * float(np.min(hi - lo)))
    s = np.asarray(M.Manifold.sphere(radius, segments).to_mesh().vert_properties, dtype=np.float64)[:, :3]
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    corners = corners + np.sign(0.5 * (lo + hi) - corners) * radius
    return hull((corners[:, None, :] + s[None, :, :]).reshape(-1, 3))


def resample_polyline(points, n, closed=False):
    """`n` points spaced evenly by arc length along a polyline (closed: last point not repeated)."""
    p = np.asarray(points, dtype=np.float64)
    if closed:
        p = np.vstack([p, p[:1]])
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n, endpoint=not closed)
    return np.stack([np.interp(t, s, p[:, k]) for k in range(p.shape[1])], axis=1)


def tube(points, half_n, half_b, *, closed=False, segments=16, binormal=(0.0, 1.0, 0.0), squareness=2.0):
    """A swept tube along a planar curve, closed at its ends with flat caps (or a closed loop).

    Parameters
    ----------
    points : (M, 3) float
        Centre-line points, lying in the plane normal to `binormal`.
    half_n, half_b : float or (M,) float
        Half-sizes of the cross-section within the curve's plane (`half_n`) and along `binormal`
        (`half_b`); arrays let the tube taper along its length.
    squareness : float
        Superellipse exponent of the cross-section: 2 is an ellipse, larger is a rounded rectangle.
    """
    p = np.asarray(points, dtype=np.float64)
    m = len(p)
    b = np.asarray(binormal, dtype=np.float64)
    b = b / np.linalg.norm(b)
    if closed:
        t = np.roll(p, -1, axis=0) - np.roll(p, 1, axis=0)
    else:
        t = np.gradient(p, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    nrm = np.cross(b, t)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    hn = np.broadcast_to(np.asarray(half_n, dtype=np.float64), (m,))
    hb = np.broadcast_to(np.asarray(half_b, dtype=np.float64), (m,))
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    c, s = np.cos(phi), np.sin(phi)
    e = 2.0 / squareness
    c, s = np.sign(c) * np.abs(c) ** e, np.sign(s) * np.abs(s) ** e
    rings = p[:, None, :] + (hn[:, None] * c[None, :])[..., None] * nrm[:, None, :] + (hb[:, None] * s[None, :])[
        ..., None
    ] * b[None, None, :]
    verts = rings.reshape(-1, 3)
    k = segments
    i = np.arange(m if closed else m - 1)[:, None]
    j = np.arange(k)[None, :]
    a0 = i * k + j
    a1 = i * k + (j + 1) % k
    b0 = ((i + 1) % m) * k + j
    b1 = ((i + 1) % m) * k + (j + 1) % k
    faces = [np.stack([a0, b0, a1], -1).reshape(-1, 3), np.stack([a1, b0, b1], -1).reshape(-1, 3)]
    if not closed:
        c0, c1 = len(verts), len(verts) + 1
        verts = np.vstack([verts, p[0], p[-1]])
        jj = np.arange(k)
        faces.append(np.stack([np.full(k, c0), jj, (jj + 1) % k], -1))
        faces.append(np.stack([np.full(k, c1), (m - 1) * k + (jj + 1) % k, (m - 1) * k + jj], -1))
    return from_arrays(verts, np.vstack(faces))


def min_turn_radius(points, closed=False):
    """Smallest radius of curvature along a polyline (from the turning angle per unit length)."""
    p = np.asarray(points, dtype=np.float64)
    if closed:
        prev, nxt = np.roll(p, 1, axis=0), np.roll(p, -1, axis=0)
        mid = p
    else:
        prev, mid, nxt = p[:-2], p[1:-1], p[2:]
    d0, d1 = mid - prev, nxt - mid
    l0, l1 = np.linalg.norm(d0, axis=1), np.linalg.norm(d1, axis=1)
    cosang = np.clip(np.einsum("ij,ij->i", d0, d1) / (l0 * l1), -1.0, 1.0)
    ang = np.arccos(cosang)
    with np.errstate(divide="ignore"):
        rad = 0.5 * (l0 + l1) / ang
    return float(np.min(rad)) if len(rad) else np.inf


def to_trimesh(manifold):
    """A trimesh.Trimesh in the evaluation frame, with canonical vertex and face order.

    Frame: min z = 0 and the xy bounding-box centre at the origin. Vertices are sorted
    lexicographically and faces rotated (keeping their winding) to start at their smallest index,
    then sorted, so equal geometry gives identical arrays.
    """
    import trimesh

    mesh = manifold.to_mesh64()
    v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3].copy()
    f = np.asarray(mesh.tri_verts, dtype=np.int64)
    lo, hi = v.min(0), v.max(0)
    v -= np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]])
    v[np.abs(v) < 1e-12] = 0.0
    order = np.lexsort((v[:, 2], v[:, 1], v[:, 0]))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    v = v[order]
    f = rank[f]
    shift = np.argmin(f, axis=1)
    idx = (shift[:, None] + np.arange(3)[None, :]) % 3
    f = np.take_along_axis(f, idx, axis=1)
    f = f[np.lexsort((f[:, 2], f[:, 1], f[:, 0]))]
    return trimesh.Trimesh(vertices=v, faces=f, process=False)
