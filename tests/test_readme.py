"""The README's quickstart runs as written, and with `read_points` swapped in as its comment says."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SWAP = 'points, normals = scene["points"], scene["normals"]'


def _quickstart() -> str:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("## Quickstart", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def _run(code: str, folder: Path) -> dict:
    import os

    here = os.getcwd()
    os.chdir(folder)
    try:
        names: dict = {}
        exec(compile(code, "README quickstart", "exec"), names)   # noqa: S102 - the README's own code
        return names
    finally:
        os.chdir(here)


def test_the_swap_the_comment_offers_is_a_line_of_the_snippet():
    code = _quickstart()
    line = next(ln for ln in code.splitlines() if ln.startswith(SWAP))
    assert "# or: points, normals = efem_np.io.read_points(\"scan.ply\")" in line


def test_the_swapped_line_reads_the_same_scene_from_a_scan(tmp_path):
    """The comment's alternative gives the snippet the same points and normals; the segmentation
    that follows is the one `test_quickstart_runs` runs."""
    import open3d as o3d

    code = _quickstart()
    head = code[:code.index(SWAP)] + 'points, normals = efem_np.io.read_points("scan.ply")\n'
    scene = _run(code[:code.index(SWAP)], tmp_path)["scene"]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(scene["points"].astype(np.float64)))
    pcd.normals = o3d.utility.Vector3dVector(scene["normals"].astype(np.float64))
    o3d.io.write_point_cloud(str(tmp_path / "scan.ply"), pcd)
    names = _run(head, tmp_path)
    np.testing.assert_allclose(names["points"], scene["points"], atol=1e-6)
    np.testing.assert_allclose(names["normals"], scene["normals"], atol=1e-6)


@pytest.mark.slow
def test_quickstart_runs(tmp_path):
    pytest.importorskip("matplotlib")
    names = _run(_quickstart(), tmp_path)
    seg = names["seg"]
    assert len(seg) >= 1 and seg.masks.shape == (len(seg), len(names["points"]))
    assert (tmp_path / "result.npz").is_file() and (tmp_path / "scene.png").is_file()
    assert len(list((tmp_path / "meshes").glob("*.ply"))) == len(seg)
