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
