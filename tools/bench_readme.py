"""Rewrite the benchmark table of this repository's README from a finished run, without running anything.

    python tools/bench_readme.py runs/bench-r2              # README.md's table from runs/bench-r2/bench.json
    python tools/bench_readme.py runs/bench-r2 --readme OTHER.md

`efem-np bench --readme FILE` writes the same text while it runs; this is for a run already made
(a folder copied from another machine, or a run made without ``--readme``). The table goes between
the lines ``<!-- efem-np bench: begin -->`` and ``<!-- efem-np bench: end -->``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    sys.path.insert(0, str(REPO))
    from efem_np.bench import format_markdown, update_readme

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="an `efem-np bench --out` folder (holding bench.json)")
    parser.add_argument("--readme", type=Path, default=REPO / "README.md",
                        help="the markdown file to rewrite (default: this repository's README.md)")
    args = parser.parse_args(argv)

    report = json.loads((args.run / "bench.json").read_text(encoding="utf-8"))
    update_readme(args.readme, format_markdown(report, title=False))
    print(f"rewrote the bench table of {args.readme} from {args.run / 'bench.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
