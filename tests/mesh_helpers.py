"""Meshes shared by the geometry and training-data tests."""

from pathlib import Path

import numpy as np
import trimesh

# The development meshes beside the repository; the tests that read them skip when it is absent.
REAL_MESHES = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes"


def sphere(radius=0.4, subdivisions=4):
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)


def sphere_with_hole(radius=0.4, n_remove=6):
    """An icosphere missing the faces nearest its north pole: a small hole, not watertight."""
    m = sphere(radius)
    order = np.argsort(-m.triangles_center[:, 2])
    keep = np.ones(len(m.faces), bool)
    keep[order[:n_remove]] = False
    out = trimesh.Trimesh(m.vertices, m.faces[keep], process=False)
    assert not out.is_watertight
    return out


def box_sdf(p, half):
    q = np.abs(p) - half
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
