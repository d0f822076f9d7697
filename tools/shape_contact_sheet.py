"""Contact sheet of procedurally generated shapes: one PNG with a grid of shaded renders.

Needs matplotlib (the `notebooks` extra). Headless (Agg).

    python tools/shape_contact_sheet.py mug /tmp/sheets/mug.png --n 16 --seed0 0
    python tools/shape_contact_sheet.py chair /tmp/chair.png --compare ../shared/data/meshes/chair/*.ply

Every panel of a sheet is drawn at the same metric scale (the largest extent on the sheet), so sizes
compare across panels; each is labelled with its seed, its extents in metres and its face count.
`--compare` appends other meshes (e.g. real ones) to the grid, at the same scale, for comparing
proportions. The renderer is an orthographic painter's-algorithm rasteriser of Lambert-shaded
triangles (back faces culled for watertight meshes, two-sided shading otherwise).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _view_basis(azimuth_deg: float, elevation_deg: float):
    """Orthonormal (right, up, towards-camera) vectors of a camera on a sphere around the object."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    toward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.cross([0.0, 0.0, 1.0], toward)
    right /= np.linalg.norm(right)
    up = np.cross(toward, right)
    return right, up, toward


def raycast_image(mesh, *, azimuth=-60.0, elevation=25.0, half_size=None, pixels=320, colour=(0.55, 0.7, 0.9)):
    """(pixels, pixels, 4) RGBA float image of `mesh`: orthographic ray casting, normal shading."""
    import open3d as o3d

    right, up, toward = _view_basis(azimuth, elevation)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    centre = 0.5 * (v.min(0) + v.max(0))
    if half_size is None:
        half_size = 0.5 * float(np.linalg.norm(mesh.extents)) * 1.05
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor((v - centre).astype(np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32))
    )
    s = (np.arange(pixels) + 0.5) / pixels * 2.0 - 1.0
    uu, vv = np.meshgrid(s * half_size, -s * half_size)
    far = 4.0 * half_size
    origins = uu[..., None] * right + vv[..., None] * up + far * toward
    dirs = np.broadcast_to(-toward, origins.shape)
    rays = np.concatenate([origins, dirs], -1).reshape(-1, 6).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy().reshape(pixels, pixels)
    n = hit["primitive_normals"].numpy().reshape(pixels, pixels, 3).astype(np.float64)
    ok = np.isfinite(t)
    n = n * np.where((n @ toward) < 0, -1.0, 1.0)[..., None]
    light = np.array([0.35, -0.25, 0.9]) * 0.6 + toward * 0.4
    light /= np.linalg.norm(light)
    lam = np.clip(n @ light, 0.0, 1.0)
    depth = np.where(ok, (t - far + half_size) / (2 * half_size), 0.0)
    shade = (0.22 + 0.78 * lam) * (1.0 - 0.25 * np.clip(depth, 0, 1))
    img = np.ones((pixels, pixels, 4))
    rgb = np.clip(np.asarray(colour)[None, None, :] * shade[..., None] + 0.1 * shade[..., None], 0, 1)
    img[..., :3] = np.where(ok[..., None], rgb, 1.0)
    return img


def draw_mesh(ax, mesh, *, azimuth=-60.0, elevation=25.0, half_size=None, colour=(0.55, 0.7, 0.9)):
    """Draw `mesh` (a trimesh.Trimesh) into the 2-D matplotlib axes `ax`, centred on its bounding box."""
    if half_size is None:
        half_size = 0.5 * float(np.linalg.norm(mesh.extents)) * 1.05
    try:
        img = raycast_image(mesh, azimuth=azimuth, elevation=elevation, half_size=half_size, colour=colour)
    except ImportError:
        img = None
    if img is not None:
        ax.imshow(img, extent=(-half_size, half_size, -half_size, half_size), interpolation="lanczos")
        ax.set_aspect("equal")
        ax.axis("off")
        return
    from matplotlib.collections import PolyCollection

    right, up, toward = _view_basis(azimuth, elevation)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    centre = 0.5 * (v.min(0) + v.max(0))
    v = v - centre
    tri = v[f]  # (F, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 0
    tri, n = tri[keep], n[keep] / norm[keep, None]
    facing = n @ toward
    if mesh.is_watertight:
        sel = facing > 0
        tri, n, facing = tri[sel], n[sel], facing[sel]
    else:
        n = n * np.sign(facing + 1e-12)[:, None]  # two-sided
    light = np.array([0.35, -0.25, 0.9]) * 0.6 + toward * 0.4
    light /= np.linalg.norm(light)
    lam = np.clip(n @ light, 0.0, 1.0)
    shade = 0.25 + 0.75 * lam
    depth = (tri @ toward).mean(1)
    order = np.argsort(depth)  # far to near
    tri, shade = tri[order], shade[order]
    xy = np.stack([tri @ right, tri @ up], axis=-1)
    colours = np.clip(np.asarray(colour)[None, :] * shade[:, None] + 0.08 * shade[:, None], 0, 1)
    pc = PolyCollection(xy, facecolors=colours, edgecolors=colours, linewidths=0.2, antialiased=False)
    ax.add_collection(pc)
    if half_size is None:
        half_size = 0.5 * float(np.linalg.norm(mesh.extents)) * 1.05
    ax.set_xlim(-half_size, half_size)
    ax.set_ylim(-half_size, half_size)
    ax.set_aspect("equal")
    ax.axis("off")


def contact_sheet(meshes, labels, out, *, ncols=None, azimuth=-60.0, elevation=25.0, title=None, colours=None):
    """Write a PNG grid of `meshes` (trimesh.Trimesh list) with one label each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(meshes)
    ncols = ncols or int(math.ceil(math.sqrt(k)))
    nrows = int(math.ceil(k / ncols))
    half = 0.5 * max(float(np.linalg.norm(m.extents)) for m in meshes) * 1.02
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.0 * ncols, 3.15 * nrows), squeeze=False)
    for i, ax in enumerate(axes.ravel()):
        if i >= k:
            ax.axis("off")
            continue
        c = colours[i] if colours is not None else (0.55, 0.7, 0.9)
        draw_mesh(ax, meshes[i], azimuth=azimuth, elevation=elevation, half_size=half, colour=c)
        ax.set_title(labels[i], fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("category", help="a category of efem_np.shapes.CATEGORIES")
    p.add_argument("out", help="output PNG path")
    p.add_argument("--n", type=int, default=16, help="number of generated shapes (default 16)")
    p.add_argument("--seed0", type=int, default=0, help="first seed; seeds are seed0 … seed0+n-1")
    p.add_argument("--compare", nargs="*", default=[], help="extra mesh files drawn at the same scale")
    p.add_argument("--azimuth", type=float, default=-60.0)
    p.add_argument("--elevation", type=float, default=25.0)
    args = p.parse_args(argv)

    import trimesh

    from efem_np.shapes import generate

    meshes, labels, colours = [], [], []
    t0 = time.perf_counter()
    for s in range(args.seed0, args.seed0 + args.n):
        m = generate(args.category, s)
        e = m.extents
        meshes.append(m)
        labels.append(f"seed {s}: {e[0]:.3f}×{e[1]:.3f}×{e[2]:.3f} m, {len(m.faces)} f")
        colours.append((0.55, 0.7, 0.9))
    dt = (time.perf_counter() - t0) / max(args.n, 1)
    for path in args.compare:
        m = trimesh.load(path, force="mesh")
        e = m.extents
        meshes.append(m)
        labels.append(f"{Path(path).stem[:28]}: {e[0]:.3f}×{e[1]:.3f}×{e[2]:.3f}")
        colours.append((0.9, 0.65, 0.5))
    contact_sheet(
        meshes,
        labels,
        args.out,
        azimuth=args.azimuth,
        elevation=args.elevation,
        title=f"{args.category}: seeds {args.seed0}–{args.seed0 + args.n - 1} ({dt * 1000:.0f} ms/shape)",
        colours=colours,
    )
    print(f"wrote {args.out} ({args.n} shapes, {dt * 1000:.1f} ms per shape)")


if __name__ == "__main__":
    main()
