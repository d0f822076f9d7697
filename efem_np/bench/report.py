"""What a run writes for readers: the markdown tables, the paper's figures beside ours, the pictures,
and the ``--readme FILE`` section between two marker lines.

`format_markdown` turns a report (``bench.json``'s content) into ``bench.md``; `update_readme`
writes the same tables, without the title, between the lines `README_BEGIN` and `README_END` of
any markdown file.
"""

from __future__ import annotations

import json
import math
import os
import pathlib

import numpy as np

from ..evaluation.ap import format_masks
from .suite import LABELS, SOURCES, BenchSet

__all__ = ["PAPER_EFEM", "README_BEGIN", "README_END", "format_markdown", "paper_table", "update_readme",
           "set_pictures"]

README_BEGIN = "<!-- efem-np bench: begin -->"
README_END = "<!-- efem-np bench: end -->"
_TITLES = {"generated": "Generated shapes, held-out seeds", "meshes": "Real meshes",
           "dev": "Development scenes from an independent generator"}


# -- the tables --------------------------------------------------------------------------------------

def _num(v, fmt="{:.3f}") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


def _secs(v) -> str:
    if v is None:
        return "-"
    return f"{v:.1f}" if v >= 10 else f"{v:.2f}"


def _header(report: dict) -> list:
    m, s = report["machine"], report["settings"]
    runs = [r for r in report.get("scenes", []) if r.get("status") == "ok"]
    # the records say when and under what load each result was measured (a rerun may reuse them all)
    dates = sorted(r["date"][:10] for r in runs if r.get("date")) or [m["date"][:10]]
    when = dates[0] if dates[0] == dates[-1] else f"{dates[0]} to {dates[-1]}"
    loads = [r["load_average"] for r in runs if r.get("load_average") is not None]
    if loads:
        load = (f"; 1-minute load average when the methods started: median {np.median(loads):.1f}, "
                f"max {max(loads):.1f}" + (" (other work was running)" if max(loads) >= 0.5 else ""))
    elif m.get("load_average"):  # records from before loads were kept: only the load of this run is known
        load = f"; 1-minute load average when this table was made: {m['load_average'][0]:.1f}"
    else:
        load = ""
    threads = m.get("threads") or "all cores"
    lines = [f"Measured {when} with efem_np {m['efem_np']} on {m['cpu']}, {m['cores']} cores "
             f"({m['usable_cores']} usable)"
             + (f", {m['memory_gib']:g} GiB memory" if m.get("memory_gib") else "")
             + f"; Python {m['python']}, NumPy {m['numpy']}; EFEM threads: {threads}{load}."]
    suite = "quick suite" if s["quick"] else "full suite"
    from ..scenes.generate import HELD_OUT_SEED

    n = s["scenes_per_setup"]
    efem = ""
    if "efem" in s["methods"]:
        efem = (f"; EFEM settings on top of each prior's preset: {json.dumps(s['efem_preset_overrides'])}"
                if s.get("efem_preset_overrides") else "; EFEM with each prior's own preset")
    lines.append(f"{suite.capitalize()}, {n} scene{'s' if n != 1 else ''} per generated set (scene seeds "
                 f"{s['scene_seeds']}; generated shapes have seeds from {HELD_OUT_SEED:,}, the priors' training "
                 f"and validation shapes 0-499 and 1,000,000 +); methods: {', '.join(s['methods'])}{efem}"
                 + (f"; sets: {s['setups']}" if s.get("setups") else "") + ".")
    base = [r["import_rss_mib"] for r in report.get("scenes", []) if r.get("import_rss_mib") is not None]
    base = f", about {np.median(base):.0f} MiB of it before the method starts" if base else ""
    lines.append("AP is the mean over IoU 0.50:0.05:0.90 (ScanNet style), AP50 and AP25 at IoU 0.5 and 0.25. "
                 "Mask recall / precision: medians over the objects whose best mask (highest IoU, whatever its "
                 "confidence) has IoU 0.5 or more, with how many objects that is of all. "
                 "Seconds: median wall time of the method on one loaded scene. Peak MiB: the largest peak resident "
                 "memory of the process that ran one scene (each scene runs in a fresh process; the figure "
                 f"includes Python and the libraries{base}).")
    return lines


PAPER_EFEM = {("mug", "z"): (78.4, 99.8), ("mug", "so3"): (79.3, 99.8), ("mug", "pile"): (68.2, 96.8),
              ("mug", "tree"): (68.8, 99.0), ("mug", "box"): (59.9, 77.0), ("mug", "shelf"): (48.7, 72.4),
              ("chair", "z"): (93.1, 99.2), ("chair", "so3"): (86.1, 97.4), ("chair", "pile"): (75.3, 88.0),
              ("chair", "room"): (24.6, 50.8),
              ("kitchen", "z"): (69.4, 83.4), ("kitchen", "so3"): (67.6, 83.1), ("kitchen", "pile"): (60.1, 78.9)}
"""The paper's EFEM AP / AP50 (%) on its synthetic test scenes (SynMugs, SynChairs, SynKit: its
compact results tables), per (category, setup); for the chair ``room``, its ScanNet chairs (real
scans, the nearest the paper has to a furnished room)."""


def paper_table(report: dict) -> list:
    """Lines of the AP / AP50 comparison with the paper's figures, for the sets the paper has."""
    # by set name: a range-end set (mug_z_wide) has the category and setup of the paper's mug_z
    rows = {(r["source"], r["set"], r["method"]): r for r in report["rows"]}
    named = {f"{cat}_{setup}" for cat, setup in PAPER_EFEM}
    if not any(k[0] in ("meshes", "generated") and k[2] == "efem" and k[1] in named
               and rows[k]["ap"] is not None for k in rows):
        return []

    def cell(source, cat, setup, method):
        r = rows.get((source, f"{cat}_{setup}", method))
        if r is None or r["ap"] is None or r["status"] in ("failed", "no prior", "no scenes"):
            return "-"
        return f"{100 * r['ap']:.1f} / {100 * r['ap50']:.1f}"

    lines = ["### Against the paper", "",
             "AP / AP50 in %. The paper's EFEM figures are on its synthetic test scenes of ShapeNet objects "
             "(SynMugs, SynChairs, SynKit), and for chair_room its ScanNet chairs; efem_np's are on this suite's "
             "scenes of the same setup.", "",
             "| set | paper EFEM | EFEM, real meshes | EFEM, generated shapes | DBSCAN, real meshes |",
             "|---|---|---|---|---|"]
    for (cat, setup), (ap, ap50) in PAPER_EFEM.items():
        ours = [cell(src, cat, setup, m) for src, m in (("meshes", "efem"), ("generated", "efem"),
                                                         ("meshes", "dbscan"))]
        if all(c == "-" for c in ours):
            continue
        agnostic = any(r.get("class_agnostic") for k, r in rows.items() if k[1] == f"{cat}_{setup}")
        lines.append(f"| {cat}_{setup}{' (class-agnostic)' if agnostic else ''} | {ap:.1f} / {ap50:.1f} | "
                     + " | ".join(ours) + " |")
    return lines + [""]


def format_markdown(report: dict, *, title: bool = True) -> str:
    """The markdown tables of a report (``bench.json``): one section per source of scenes.

    Parameters
    ----------
    report : dict
        ``bench.json``'s content (`run_suite` writes it).
    title : bool
        Start with a ``# efem_np benchmark`` heading (``bench.md``); without it the text starts
        with the machine and settings, for a README section (the sources are ``###`` headings).
    """
    lines = (["# efem_np benchmark", ""] if title else []) + _header(report) + [""]
    for note in report.get("notes", []):
        lines += [f"Note: {note}.", ""]
    for source in SOURCES:
        rows = [r for r in report["rows"] if r["source"] == source]
        if not rows:
            continue
        title = _TITLES[source]
        where = report["settings"].get("meshes" if source == "meshes" else "dev_scenes" if source == "dev" else "")
        lines += [f"### {title}" + (f" ({where})" if where else ""), "",
                  "| set | scenes | objects | method | AP | AP50 | AP25 | mask recall / precision | s / scene "
                  "| peak MiB | notes |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            objs = r.get("objects_per_scene")
            objs = "-" if not objs else (f"{objs[0]}" if objs[0] == objs[1] else f"{objs[0]}-{objs[1]}")
            if r["status"] in ("no prior", "no scenes"):
                cells = [r["status"]] * 3 + ["-", "-", "-"]
            elif r["status"] == "failed":
                cells = ["failed"] * 3 + ["-", "-", "-"]
            else:
                cells = [_num(r["ap"]), _num(r["ap50"]), _num(r["ap25"]), format_masks(r.get("masks")),
                         _secs(r["median_seconds"]), _num(r["peak_rss_mib"], "{:.0f}")]
            note = "; ".join(r["notes"]).replace("|", "/")
            lines.append(f"| {r['set']} | {r['scenes']} | {objs} | {r['label']} | " + " | ".join(cells)
                         + f" | {note} |")
        for mean in report.get("means", []):
            if mean["source"] == source and mean["sets"]:
                of = "" if mean["sets"] == mean["of"] else f"over {mean['sets']} of {mean['of']} sets"
                lines.append(f"| mean | | | {LABELS[mean['method']]} | {_num(mean['ap'])} | {_num(mean['ap50'])} | "
                             f"{_num(mean['ap25'])} | | | | {of} |")
        lines.append("")
    return "\n".join(lines + paper_table(report))


def update_readme(path, table: str) -> None:
    """Replace the text between the lines `README_BEGIN` and `README_END` of `path` with `table`.

    Parameters
    ----------
    path : str or path-like
        A markdown file holding both marker lines, begin before end.
    table : str
        The new text (``format_markdown(report, title=False)``).
    """
    from ..io import atomic_write

    p = pathlib.Path(os.fspath(path))
    text = p.read_text(encoding="utf-8")
    i, j = text.find(README_BEGIN), text.find(README_END)
    if i < 0 or j < i:
        raise ValueError(f"The parameter `path` must be a file holding {README_BEGIN} and then {README_END}; "
                         f"{str(p)!r} does not")
    new = text[: i + len(README_BEGIN)] + "\n" + table.strip() + "\n" + text[j:]
    with atomic_write(p, "w") as f:
        f.write(new)


# -- the pictures ------------------------------------------------------------------------------------

def set_pictures(out: pathlib.Path, bset: BenchSet, paths: list, method_recs: dict, evaluations: dict) -> list:
    """Write a set's pictures under ``OUT/pictures/<source>/``; return the paths written or kept.

    ``<set>.pr.png``: the precision-recall curves at IoU 0.5 of every method that ran, on the
    set's scenes; ``<set>.<scene>.efem.png``: EFEM's result on the set's first scene (points by
    instance, oriented boxes, confidences; result files hold no meshes). A picture newer than
    every result it shows is kept, so a resumed run redraws only what changed.
    """
    from .. import viz

    folder = out / "pictures" / bset.source
    ran = {m: recs for m, recs in method_recs.items()
           if any(r.get("status") == "ok" for r in recs)}
    if not ran:
        return []
    folder.mkdir(parents=True, exist_ok=True)
    written = []

    def stale(picture, recs):
        results = [pathlib.Path(r["result"]) for r in recs if r.get("status") == "ok"]
        return not picture.is_file() or any(r.stat().st_mtime > picture.stat().st_mtime for r in results)

    pr = folder / f"{bset.name}.pr.png"
    if stale(pr, [r for recs in ran.values() for r in recs]):
        viz.plot_pr_curves({LABELS[m]: evaluations[m] for m in ran}, iou=0.5, path=pr,
                           title=f"{bset.source}/{bset.name}, IoU 0.5")
    written.append(pr)
    first = [(p, r) for p, r in zip(paths, method_recs.get("efem", [])) if r.get("status") == "ok"]
    if first:
        path, rec = first[0]
        picture = folder / f"{bset.name}.{path.stem}.efem.png"
        if stale(picture, [rec]):
            viz.plot_segmentation(rec["result"], str(path), views=("oblique",), path=picture,
                                  title=f"{bset.source}/{bset.name}/{path.stem}: EFEM")
        written.append(picture)
    return written
