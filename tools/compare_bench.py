"""Side-by-side EFEM rows of two `efem-np bench` runs (e.g. the faithful presets and a faster variant).

    python tools/compare_bench.py runs/bench-faithful/bench.json runs/bench-fast/bench.json \
        --labels faithful fast

Prints one markdown table over the (source, set) pairs both runs scored with EFEM: AP / AP50 of
each, the difference (second minus first), and the median seconds and peak MiB per scene of each,
then the means over those sets. Only rows with numbers in both runs count; the scenes must be the
same ones (copy or reuse one run's `scenes/` folder), which the script checks by the scene file
names and point counts the two bench.json files record.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _efem_rows(report: dict) -> dict:
    return {(r["source"], r["set"]): r for r in report["rows"]
            if r["method"] == "efem" and r.get("ap") is not None and r["status"] in ("ok", "partial")}


def _scenes_of(report: dict) -> dict:
    """(source, set) -> {(scene file name, points)} of the scenes EFEM ran on."""
    out = {}
    for rec in report.get("scenes", []):
        if rec.get("method") == "efem":
            out.setdefault((rec["source"], rec["set"]), set()).add((Path(rec["scene"]).name, rec.get("n_points")))
    return out


def compare(a: dict, b: dict, labels=("A", "B")) -> str:
    ra, rb = _efem_rows(a), _efem_rows(b)
    sa, sb = _scenes_of(a), _scenes_of(b)
    keys = [k for k in ra if k in rb]
    mismatched = [k for k in keys if sa.get(k) != sb.get(k)]
    if mismatched:
        raise SystemExit(f"compare_bench: the runs scored different scenes in {mismatched}")
    la, lb = labels
    lines = [f"| source | set | {la} AP / AP50 | {lb} AP / AP50 | Δ AP / AP50 | {la} s | {lb} s | {la} MiB | {lb} MiB |",
             "|---|---|---|---|---|---|---|---|---|"]
    for k in keys:
        x, y = ra[k], rb[k]
        lines.append(f"| {k[0]} | {k[1]} | {x['ap']:.3f} / {x['ap50']:.3f} | {y['ap']:.3f} / {y['ap50']:.3f} | "
                     f"{y['ap'] - x['ap']:+.3f} / {y['ap50'] - x['ap50']:+.3f} | {x['median_seconds']:.1f} | "
                     f"{y['median_seconds']:.1f} | {x['peak_rss_mib']:.0f} | {y['peak_rss_mib']:.0f} |")
    if keys:
        ap = [np.mean([ra[k]["ap"] for k in keys]), np.mean([rb[k]["ap"] for k in keys])]
        ap50 = [np.mean([ra[k]["ap50"] for k in keys]), np.mean([rb[k]["ap50"] for k in keys])]
        lines.append(f"| mean of {len(keys)} sets | | {ap[0]:.3f} / {ap50[0]:.3f} | {ap[1]:.3f} / {ap50[1]:.3f} | "
                     f"{ap[1] - ap[0]:+.3f} / {ap50[1] - ap50[0]:+.3f} | | | | |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("first", type=Path, help="bench.json of the reference run")
    ap.add_argument("second", type=Path, help="bench.json of the run compared with it")
    ap.add_argument("--labels", nargs=2, default=("A", "B"), metavar=("FIRST", "SECOND"))
    args = ap.parse_args(argv)
    a, b = (json.loads(p.read_text(encoding="utf-8")) for p in (args.first, args.second))
    print(compare(a, b, args.labels))
    return 0


if __name__ == "__main__":
    sys.exit(main())
