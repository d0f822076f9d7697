"""make-scenes → baseline → eval through the command line, and their input errors."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from efem_np import cli

REPO = Path(__file__).resolve().parents[1]


def _run(*args):
    return subprocess.run([sys.executable, "-m", "efem_np", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=300)


def test_make_scenes_baseline_eval(tmp_path):
    scenes, preds = tmp_path / "scenes", tmp_path / "preds"
    preview = importlib.util.find_spec("matplotlib") is not None
    res = _run("make-scenes", "--category", "mug", "--setup", "z", "--n", "2", "--out", scenes / "mug_z",
               "--seed", "3", "--objects", "3", "--width", "320", "--height", "240", "--quiet",
               *([] if preview else ["--no-preview"]))
    assert res.returncode == 0, res.stderr
    expected = ["scene_000.npz", "scene_001.npz"] + (["scene_000.png", "scene_001.png"] if preview else [])
    assert sorted(p.name for p in (scenes / "mug_z").iterdir()) == sorted(expected)
    res = _run("baseline", scenes, "--out", preds, "--quiet")
    assert res.returncode == 0, res.stderr
    assert (preds / "mug_z" / "scene_001.result.npz").is_file()
    res = _run("eval", "--gt", scenes, "--pred", preds)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.strip().splitlines()
    assert lines[0].startswith("| category | setup |")
    summary = json.loads(lines[-1])
    group = summary["groups"][0]
    assert (group["category"], group["setup"], group["scenes"]) == ("mug", "z", 2)
    # three upright mugs apart from each other: the baseline finds them all
    assert group["ap50"] == pytest.approx(1.0)


@pytest.mark.parametrize("args, message", [
    (["make-scenes", "--category", "mug", "--setup", "z", "--n", "0", "--out", "{tmp}"], "--n must be >= 1"),
    (["make-scenes", "--category", "chair", "--setup", "tree", "--out", "{tmp}"], "for chair"),
    (["make-scenes", "--category", "mug", "--setup", "z", "--out", "{tmp}", "--meshes", "{tmp}/nope"],
     "--meshes folder"),
    (["make-scenes", "--category", "mug", "--setup", "z", "--out", "{tmp}", "--size", "0.2", "0.1"],
     "--size must be LO HI"),
    (["make-scenes", "--category", "chair", "--setup", "room", "--out", "{tmp}", "--voxel", "0"],
     "--voxel must be a size in metres"),
    (["eval", "--gt", "{tmp}/nope", "--pred", "{tmp}"], "does not exist"),
    (["baseline", "{tmp}/nope.npz", "--out", "{tmp}"], "does not exist"),
    (["baseline", "{tmp}", "--out", "{tmp}"], "holds no scene"),
    (["baseline", "{tmp}", "--out", "{tmp}", "--eps", "0"], "--eps must be > 0"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    code = cli.main([a.format(tmp=tmp_path) for a in args])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and len(err.strip().splitlines()) == 1


def test_make_scenes_voxel_sets_the_point_spacing(tmp_path):
    from efem_np.io import read_scene

    base = ["make-scenes", "--category", "mug", "--setup", "z", "--n", "1", "--objects", "2", "--seed", "5",
            "--width", "160", "--height", "120", "--quiet", "--no-preview", "--out"]
    assert cli.main(base + [str(tmp_path / "own")]) == 0
    assert cli.main(base + [str(tmp_path / "coarse"), "--voxel", "0.02"]) == 0
    own, coarse = (read_scene(tmp_path / d / "scene_000.npz") for d in ("own", "coarse"))
    # the same scene, sampled more sparsely over its surfaces (the small images already sample it
    # more sparsely than the own 3 mm voxels)
    assert list(coarse["object_names"]) == list(own["object_names"])
    assert len(coarse["points"]) < len(own["points"]) / 4
    for g in range(2):
        assert 0 < (coarse["instance"] == g).sum() < (own["instance"] == g).sum() / 4


def test_make_scenes_default_works_without_matplotlib(tmp_path, monkeypatch, capsys):
    import efem_np._extras as extras

    monkeypatch.setattr(extras, "available", lambda module: module != "matplotlib")
    args = ["make-scenes", "--category", "mug", "--setup", "z", "--n", "1", "--out", str(tmp_path), "--objects", "2",
            "--width", "160", "--height", "120", "--quiet"]
    assert cli.main(args) == 0
    captured = capsys.readouterr()
    assert "efem-np: note: no preview PNGs: they need matplotlib: pip install 'efem_np[viz]'" in captured.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene_000.npz"]
    assert cli.main(args + ["--preview"]) == 2
    assert "--preview needs matplotlib" in capsys.readouterr().err


def test_make_scenes_help_marks_categories_without_a_prior(capsys):
    with pytest.raises(SystemExit):
        cli._build_parser().parse_args(["make-scenes", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "no prior ships for jar" in out and "shared" not in out


def test_eval_of_results_without_categories_is_class_agnostic_and_says_so(tmp_path, capsys):
    import numpy as np

    from efem_np.io import write_scene

    instance = np.repeat(np.arange(-1, 3), 200).astype(np.int32)
    (tmp_path / "gt").mkdir()
    write_scene(tmp_path / "gt" / "scene_000.npz",
                points=np.random.default_rng(0).normal(size=(len(instance), 3)).astype(np.float32),
                instance=instance, semantic=(instance >= 0).astype(np.int32), category="mug", setup="z", seed=0)
    (tmp_path / "pred").mkdir()
    masks = np.stack([instance == k for k in range(3)])
    np.savez(tmp_path / "pred" / "scene_000.npz", masks=masks, scores=np.ones(3))   # another tool: no categories
    assert cli.main(["eval", "--gt", str(tmp_path / "gt"), "--pred", str(tmp_path / "pred")]) == 0
    captured = capsys.readouterr()
    assert "efem-np: note: mug/z: 1 of 1 predictions carry no `categories`: scored class-agnostically" in captured.err
    assert json.loads(captured.out.strip().splitlines()[-1])["mean"]["ap"] == pytest.approx(1.0)


def test_segment_help_states_units_and_the_shipped_priors(capsys):
    from efem_np.prior import shipped_categories

    with pytest.raises(SystemExit):
        cli._build_parser().parse_args(["segment", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "in metres with Z up" in out and "--units {m,cm,mm}" in out
    assert f"a shipped prior ({', '.join(shipped_categories())})" in out and "shared" not in out
