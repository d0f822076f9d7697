"""`efem-np bench`: the quick suite end to end, resuming, a missing prior, failures, bad input.

The quick suite (one generated scene of 3 upright mugs, EFEM with light settings) runs once per
module; the other tests work on copies of its output folder, so they reuse its scene and results.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from efem_np import bench, cli
from efem_np.bench import records, scoring, suite
from efem_np.bench.report import paper_table
from efem_np._resources import shipped_weights_dir

DEV = Path(__file__).resolve().parents[2] / "shared" / "data" / "scenes"
HAS_MUG = (shipped_weights_dir() / "mug.npz").exists()


def _strict_json(path: Path):
    def refuse(name):
        raise ValueError(f"{path} holds {name}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def _table_rows(md: str) -> list[list[str]]:
    """The cells of every table row of a markdown text (header and separator lines left out)."""
    rows = []
    for line in md.splitlines():
        if line.startswith("|") and not line.startswith("|---") and not line.startswith("| set |"):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


def _row(report: dict, method: str, source: str = "generated", name: str = "mug_z") -> dict:
    return next(r for r in report["rows"] if (r["method"], r["source"], r["set"]) == (method, source, name))


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """The quick suite run once through the command line; (output folder, its stdout)."""
    out = tmp_path_factory.mktemp("bench") / "quick"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = cli.main(["bench", "--quick", "--out", str(out), "--quiet"])
    assert code == 0
    return out, buf.getvalue()


def _copy(quick, tmp_path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(quick[0], dst)
    return dst


def test_quick_suite_writes_a_table_and_json(quick):
    out, stdout = quick
    md = (out / "bench.md").read_text()
    assert md in stdout
    report = _strict_json(out / "bench.json")
    assert report["counts"] == {"scenes_made": 1, "scenes_reused": 0, "runs": 2, "runs_reused": 0, "failed": 0}
    machine = report["machine"]
    assert machine["cores"] >= 1 and machine["cpu"] and machine["date"][:4].isdigit()
    assert f"{machine['cores']} cores" in md and machine["date"][:10] in md

    main_table, _, paper = md.partition("### Against the paper")
    cells = {r[3]: r for r in _table_rows(main_table) if r[0] == "mug_z"}
    assert set(cells) == {"DBSCAN", "EFEM (mug)"}
    db = _row(report, "dbscan")
    assert db["status"] == "ok" and db["scenes"] == 1 and db["objects_per_scene"] == [3, 3]
    # three separate upright mugs on a table: clustering finds them
    assert db["ap50"] > 0.5 and 0 <= db["ap"] <= db["ap50"] <= db["ap25"] <= 1
    assert db["median_seconds"] > 0 and db["peak_rss_mib"] > 10
    assert cells["DBSCAN"][4] == f"{db['ap']:.3f}" and cells["DBSCAN"][5] == f"{db['ap50']:.3f}"
    m = db["masks"]
    assert m["objects"] == 3 and 1 <= m["matched"] <= 3 and 0.5 < m["recall"] <= 1 and 0.5 < m["precision"] <= 1
    assert cells["DBSCAN"][7] == f"{m['recall']:.2f} / {m['precision']:.2f} ({m['matched']}/3)"

    ef = _row(report, "efem")
    if HAS_MUG:
        assert ef["status"] == "ok", ef
        assert 0 <= ef["ap"] <= ef["ap50"] <= ef["ap25"] <= 1
        assert ef["median_seconds"] > 0 and ef["peak_rss_mib"] > 10
        # the paper comparison: its mug z figures beside this generated set's EFEM row
        assert [r for r in _table_rows(paper) if r[0] == "mug_z"] == [
            ["mug_z", "78.4 / 99.8", "-", f"{100 * ef['ap']:.1f} / {100 * ef['ap50']:.1f}", "-"]]
    else:
        assert ef["status"] == "no prior" and not paper

    # every file of the documented layout is there
    scene = out / "scenes" / "generated" / "mug_z" / "scene_000.npz"
    assert scene.is_file() and scene.with_suffix(".json").is_file()
    for method in ("dbscan",) + (("efem",) if HAS_MUG else ()):
        folder = out / "results" / method / "generated" / "mug_z"
        assert (folder / "scene_000.result.npz").is_file()
        assert _strict_json(folder / "scene_000.json")["status"] == "ok"

    # the pictures: PR curves of both methods, and EFEM's result on the scene
    pictures = out / "pictures" / "generated"
    expected = [pictures / "mug_z.pr.png"] + ([pictures / "mug_z.scene_000.efem.png"] if HAS_MUG else [])
    assert sorted(report["pictures"]) == sorted(str(p) for p in expected)
    for picture in expected:
        assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and picture.stat().st_size > 5_000
    assert "pictures in" in stdout and not report["notes"]


def test_rerun_skips_finished_work(quick, tmp_path):
    out = _copy(quick, tmp_path)
    readme = tmp_path / "README.md"
    readme.write_text(f"# project\n\n## Results\n\n{bench.README_BEGIN}\n{bench.README_END}\n\n## Tests\n")
    rows = bench.run_suite(out, quick=True, readme=readme)
    report = _strict_json(out / "bench.json")
    assert report["counts"] == {"scenes_made": 0, "scenes_reused": 1, "runs": 0, "runs_reused": 2 if HAS_MUG else 1,
                                "failed": 0}
    # pictures newer than their results are kept, not redrawn
    pr = out / "pictures" / "generated" / "mug_z.pr.png"
    assert pr.stat().st_mtime_ns == (quick[0] / "pictures" / "generated" / "mug_z.pr.png").stat().st_mtime_ns
    before = _strict_json(quick[0] / "bench.json")
    for method in ("dbscan", "efem"):
        assert _row(report, method)["ap"] == _row(before, method)["ap"]
    assert [r["method"] for r in rows] == ["efem", "dbscan"]
    text = readme.read_text()  # the same tables, without bench.md's title, between the markers
    assert text.startswith("# project\n\n## Results\n\n") and text.endswith(f"{bench.README_END}\n\n## Tests\n")
    assert "### Generated shapes" in text and "# efem_np benchmark" not in text
    assert (out / "bench.md").read_text().split("\n", 2)[2].strip() in text

    # one more scene per set: the first is reused, only the second is made and scored
    bench.run_suite(out, quick=True, methods="dbscan", scenes_per_setup=2)
    report = _strict_json(out / "bench.json")
    assert report["counts"] == {"scenes_made": 1, "scenes_reused": 1, "runs": 1, "runs_reused": 1, "failed": 0}
    assert _row(report, "dbscan")["scenes"] == 2


def test_missing_prior_is_a_row_not_a_crash(quick, tmp_path, monkeypatch):
    out = _copy(quick, tmp_path)
    monkeypatch.setattr(suite, "_shipped_priors", lambda: [])
    bench.run_suite(out, quick=True)
    report = _strict_json(out / "bench.json")
    ef, db = _row(report, "efem"), _row(report, "dbscan")
    assert ef["status"] == "no prior" and ef["ap"] is None and "weights/mug.npz is not shipped" in ef["notes"][0]
    assert db["status"] == "ok" and db["ap50"] > 0.5
    md = (out / "bench.md").read_text()
    efem_row = next(r for r in _table_rows(md) if r[0] == "mug_z" and r[3] == "EFEM (mug)")
    assert efem_row[4:7] == ["no prior"] * 3


def test_a_failing_scene_is_recorded_and_the_run_goes_on(quick, tmp_path):
    out = _copy(quick, tmp_path)
    if not HAS_MUG:
        pytest.skip("needs weights/mug.npz for EFEM to run at all")
    # a scene smaller than the smallest proposal: segment refuses it, inside the worker
    rows = bench.run_suite(out, quick=True, efem_settings={"min_proposal_size": 10_000_000})
    ef = next(r for r in rows if r["method"] == "efem")
    assert ef["status"] == "failed" and ef["failed"] == 1
    assert "ValueError" in ef["errors"][0] and "min_proposal_size" in ef["errors"][0]
    assert ef["ap"] == 0.0  # a failed scene counts as one with no detections
    assert "failed" in (out / "bench.md").read_text()
    assert next(r for r in rows if r["method"] == "dbscan")["status"] == "ok"


@pytest.mark.skipif(not DEV.is_dir(), reason=f"the development scenes are absent ({DEV}): ../shared is not there")
def test_development_scenes_are_an_outside_section(quick, tmp_path):
    out = _copy(quick, tmp_path)
    dev = tmp_path / "dev" / "mug_z"
    dev.mkdir(parents=True)
    shutil.copy(DEV / "mug_z" / "scene_000.npz", dev / "scene_000.npz")
    bench.run_suite(out, quick=True, methods=("dbscan",), dev_scenes=dev.parent)
    report = _strict_json(out / "bench.json")
    row = _row(report, "dbscan", "dev", "mug_z")
    assert row["status"] == "ok" and row["scenes"] == 1
    assert row["ap50"] == pytest.approx(1.0)  # upright mugs apart: the dev README's DBSCAN figure
    md = (out / "bench.md").read_text()
    assert "### Development scenes" in md and str(dev.parent) in md


def test_update_readme_replaces_only_the_marked_part(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"# top\n\n{bench.README_BEGIN}\nold table\n{bench.README_END}\n\ntail\n")
    bench.update_readme(readme, "| new | table |\n")
    assert readme.read_text() == f"# top\n\n{bench.README_BEGIN}\n| new | table |\n{bench.README_END}\n\ntail\n"
    (tmp_path / "plain.md").write_text("no markers\n")
    with pytest.raises(ValueError, match="`path`"):
        bench.update_readme(tmp_path / "plain.md", "x")


def test_means_skip_sets_without_numbers():
    rows = [{"source": "generated", "method": "efem", "ap": 0.5, "ap50": 0.6, "ap25": 0.7},
            {"source": "generated", "method": "efem", "ap": None, "ap50": None, "ap25": None},
            {"source": "generated", "method": "dbscan", "ap": math.nan, "ap50": math.nan, "ap25": math.nan}]
    means = {m["method"]: m for m in scoring.means(rows)}
    assert means["efem"] == {"source": "generated", "method": "efem", "sets": 1, "of": 2, "ap": 0.5, "ap50": 0.6,
                             "ap25": 0.7}
    assert means["dbscan"]["sets"] == 0 and means["dbscan"]["ap"] is None


def test_paper_table_sets_our_rows_beside_the_papers_figures():
    def row(source, cat, setup, method, ap, ap50, status="ok", suffix=""):
        return {"source": source, "set": f"{cat}_{setup}{suffix}", "category": cat, "setup": setup,
                "method": method, "ap": ap, "ap50": ap50, "status": status}

    report = {"rows": [row("meshes", "mug", "pile", "efem", 0.5, 0.75), row("meshes", "mug", "pile", "dbscan", 0.1, 0.2),
                       row("generated", "mug", "pile", "efem", None, None, "failed"),
                       # a range-end set of the same category and setup is not the paper's set
                       row("meshes", "mug", "pile", "efem", 0.2, 0.3, suffix="_wide"),
                       row("dev", "mug", "z", "efem", 0.9, 1.0)]}
    lines = paper_table(report)
    table = [line for line in lines if line.startswith("| mug")]
    # only the sets with a real-mesh or generated row; the dev scenes are not the paper's kind of set
    assert table == ["| mug_pile | 68.2 / 96.8 | 50.0 / 75.0 | - | 10.0 / 20.0 |"]
    assert paper_table({"rows": [row("meshes", "mug", "pile", "dbscan", 0.1, 0.2)]}) == []
    assert paper_table({"rows": [row("dev", "mug", "z", "efem", 0.9, 1.0)]}) == []


@pytest.mark.parametrize("kwargs, exc, message", [
    ({"methods": "efem,svm"}, ValueError, "`methods`"),
    ({"methods": 3}, TypeError, "`methods`"),
    ({"setups": "mug_zz"}, ValueError, "`setups`"),
    ({"scenes_per_setup": 0}, ValueError, "`scenes_per_setup`"),
    ({"seed": -1}, ValueError, "`seed`"),
    ({"meshes": "/no/such/meshes"}, FileNotFoundError, "`meshes`"),
    ({"dev_scenes": "/no/such/scenes"}, FileNotFoundError, "`dev_scenes`"),
    ({"priors": ["mug"]}, TypeError, "`priors`"),
    ({"priors": {"sofa": "mug"}}, ValueError, "`priors`"),
    ({"priors": {"mug": "/no/such/prior.npz"}}, FileNotFoundError, "`priors`"),
    ({"efem_settings": {"init_count": "many"}}, ValueError, "init_count"),
    ({"timeout": -1}, ValueError, "`timeout`"),
    ({"readme": "/no/such/README.md"}, FileNotFoundError, "`readme`"),
])
def test_bad_arguments_name_the_argument(tmp_path, kwargs, exc, message):
    with pytest.raises(exc, match=message):
        bench.run_suite(tmp_path / "out", quick=True, **kwargs)
    assert not (tmp_path / "out").exists()  # refused before any work


def test_out_must_not_be_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="`out`"):
        bench.run_suite(f, quick=True)


@pytest.mark.parametrize("args, message", [
    (["--scenes-per-setup", "0"], "--scenes-per-setup must be from 1 to 1000"),
    (["--methods", "efem,foo"], "--methods must name one or more of efem, dbscan"),
    (["--setups", "sofa_z"], "--setups must name sets of this suite"),
    (["--meshes", "/no/such/dir"], "--meshes folder /no/such/dir does not exist"),
    (["--prior", "chair"], "--prior must read CATEGORY=NAME_OR_FILE"),
    (["--prior", "sofa=x.npz"], "--prior category must be one of"),
    (["--set", "nonsense=1"], "unknown solver setting `nonsense`"),
    (["--timeout", "0"], "--timeout must be > 0"),
    (["--meshes", "x", "--no-meshes"], "not allowed with argument"),
])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    assert cli.main(["bench", "--quick", "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_cli_list_prints_the_sets(capsys, tmp_path):
    assert cli.main(["bench", "--out", str(tmp_path), "--list", "--no-meshes", "--no-dev-scenes",
                     "--setups", "chair,kitchen"]) == 0
    assert capsys.readouterr().out.split() == ["generated/chair_z", "generated/chair_so3", "generated/chair_pile",
                                               "generated/chair_room", "generated/kitchen_pile",
                                               "generated/chair_room_sparse"]


def test_quick_with_setups_takes_those_sets_of_the_full_suite(capsys, tmp_path):
    assert cli.main(["bench", "--quick", "--out", str(tmp_path), "--list", "--setups", "*_pile"]) == 0
    assert capsys.readouterr().out.split() == ["generated/mug_pile", "generated/chair_pile", "generated/kitchen_pile"]


def test_range_end_sets_make_their_scenes_at_the_range_end(capsys, tmp_path):
    assert cli.main(["bench", "--out", str(tmp_path), "--list", "--no-meshes", "--no-dev-scenes",
                     "--setups", "*_wide"]) == 0
    assert capsys.readouterr().out.split() == ["generated/mug_z_wide", "generated/mug_pile_wide",
                                               "generated/bowl_pile_wide"]
    sets = bench.select_sets(bench.suite_sets(), "mug_z,mug_z_wide")
    plan = suite.scene_plan(tmp_path, sets, 1, 0, False, None)
    (plain, [(path_z, spec_z)]), (wide, [(path_w, spec_w)]) = plan
    assert (plain.name, wide.name) == ("mug_z", "mug_z_wide") and path_z != path_w
    assert spec_z["settings"] == {} and spec_w["settings"] == {"size": [0.15, 0.19]}
    assert spec_z["seed"] == spec_w["seed"] and (wide.category, wide.setup) == ("mug", "z")
    # the quick suite has none
    assert not any(s.name.endswith("_wide") for s in bench.suite_sets(quick=True))
    # rooms as sparse as a real scan: their own voxel, and DBSCAN's lengths follow it
    (sparse,) = bench.select_sets(bench.suite_sets(), "chair_room_sparse")
    [(_, [(_, spec)])] = suite.scene_plan(tmp_path, [sparse], 1, 0, False, None)
    assert spec["settings"]["voxel"] == 0.04 and (sparse.category, sparse.setup) == ("chair", "room")
    assert records.dbscan_key("chair", "room", "x", voxel=0.04) != records.dbscan_key("chair", "room", "x")


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads VmHWM from /proc (Linux only)")
def test_worker_peak_memory_is_its_own_not_the_parents():
    """Linux hands a parent's peak RSS (ru_maxrss) to a child at exec; the worker must not report that."""
    import subprocess
    import sys

    ballast = bytearray(256 * 2**20)
    ballast[::4096] = b"\1" * len(ballast[::4096])  # touch every page: the parent's peak grows by 256 MiB
    code = "from efem_np.bench.worker import _peak_rss_mib; print(_peak_rss_mib())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    del ballast
    assert 1 < float(out) < 200


def test_the_worker_runs_the_suites_code_whatever_the_working_folder_holds(tmp_path, monkeypatch):
    import subprocess

    from efem_np.bench.runner import _worker_command

    shadow = tmp_path / "efem_np"
    shadow.mkdir()
    (shadow / "__init__.py").write_text("raise ImportError('the shadow copy was imported')\n")
    monkeypatch.chdir(tmp_path)
    report = tmp_path / "report.json"
    # a job without a scene: the real worker records the failure; the shadow copy could not start
    proc = subprocess.run(_worker_command({"report": str(report)}), capture_output=True, text=True)
    assert "shadow" not in proc.stderr
    assert json.loads(report.read_text())["status"] == "failed"


def test_records_follow_the_effective_solver_settings():
    # a shipped preset edited after a record was made must not reuse that record
    digest = records.settings_digest
    mug = digest(None, "mug", "mug")
    assert mug == digest({}, "mug", "mug") == digest(None, "runs/other.npz", "mug")
    assert mug != digest({"error_radius": 0.2}, "mug", "mug")
    assert mug != digest(None, "kitchen", "kitchen") == digest(None, "kitchen", "bowl")
