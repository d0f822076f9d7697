"""Orthographic views of a Z-up scene: named views, camera bases, panel extents."""

from __future__ import annotations

import math

import numpy as np

VIEWS = {"oblique": (-60.0, 30.0), "top": (-90.0, 90.0), "front": (-90.0, 0.0), "side": (0.0, 0.0)}
"""Named views: (azimuth, elevation) in degrees, Z up."""


def parse_view(view, name="view"):
    if isinstance(view, str):
        if view not in VIEWS:
            raise ValueError(f"The parameter `{name}` must be one of {', '.join(map(repr, VIEWS))} or an "
                             f"(azimuth, elevation) pair in degrees; got {view!r}")
        return view, VIEWS[view]
    try:
        az, el = (float(v) for v in view)
    except (TypeError, ValueError):
        raise ValueError(f"The parameter `{name}` must be one of {', '.join(map(repr, VIEWS))} or an "
                         f"(azimuth, elevation) pair in degrees; got {view!r}") from None
    if not (math.isfinite(az) and math.isfinite(el) and -90.0 <= el <= 90.0):
        raise ValueError(f"The parameter `{name}` must have a finite azimuth and an elevation in [-90, 90]; got {view!r}")
    return f"az {az:g}, el {el:g}", (az, el)


def view_basis(azimuth: float, elevation: float):
    """(right, up, towards the camera) unit vectors of an orthographic camera, Z up."""
    az, el = math.radians(azimuth), math.radians(elevation)
    toward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.array([-math.sin(az), math.cos(az), 0.0])
    up = np.cross(toward, right)
    return right, up / np.linalg.norm(up), toward


def frame(ax, pts, basis, margin=0.04):
    right, up, _ = basis
    if not len(pts):
        return (-1.0, 1.0, -1.0, 1.0)
    u, v = pts @ right, pts @ up
    lo_u, hi_u, lo_v, hi_v = u.min(), u.max(), v.min(), v.max()
    pad = margin * max(hi_u - lo_u, hi_v - lo_v, 1e-3)
    extent = (lo_u - pad, hi_u + pad, lo_v - pad, hi_v + pad)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    for s in ax.spines.values():
        s.set_visible(False)
    return extent


def square(extent):
    """`extent` grown to a square about its centre (the renderer's images are square)."""
    u0, u1, v0, v1 = extent
    half = 0.5 * max(u1 - u0, v1 - v0)
    cu, cv = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
    return (cu - half, cu + half, cv - half, cv + half)
