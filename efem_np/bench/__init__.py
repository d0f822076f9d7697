"""`efem-np bench`: a fixed, resumable benchmark suite of EFEM and the DBSCAN baseline.

    >>> from efem_np.bench import run_suite
    >>> rows = run_suite("runs/bench", methods=("efem", "dbscan"))                # doctest: +SKIP
    >>> rows = run_suite("runs/bench-quick", quick=True)                           # doctest: +SKIP

The pieces, in the order a run uses them:

- `efem_np.bench.suite`: the sets of scenes (generated shapes with held-out seeds, real meshes,
  development scenes), the data root ``$EFEM_NP_DATA``, and the prior EFEM uses per category;
- `efem_np.bench.runner`: `run_suite`, which makes the scenes and runs every (scene, method) pair
  in a process of its own (`efem_np.bench.worker`), timing it and reading its peak memory;
- `efem_np.bench.records`: the record beside every scene and result that lets a rerun resume;
- `efem_np.bench.scoring`: AP per set and method, and the means;
- `efem_np.bench.report`: ``bench.md``'s tables, the paper's figures beside ours, the pictures,
  and the ``--readme FILE`` section between two marker lines.
"""

from .report import PAPER_EFEM, README_BEGIN, README_END, format_markdown, update_readme
from .runner import machine_info, run_suite
from .suite import (DATA_ENV, DEFAULT_SCENES_PER_SETUP, METHODS, PRIOR_FOR, QUICK_EFEM, QUICK_SCENE, QUICK_SUITE,
                    RANGE_END_SUITE, SCENE_SEED, SUITE, BenchSet, check_methods, default_dev_scenes_dir,
                    default_meshes_dir, select_sets, suite_sets)

__all__ = ["SUITE", "RANGE_END_SUITE", "QUICK_SUITE", "QUICK_SCENE", "QUICK_EFEM", "METHODS", "PRIOR_FOR", "SCENE_SEED",
           "DEFAULT_SCENES_PER_SETUP", "DATA_ENV", "PAPER_EFEM", "README_BEGIN", "README_END", "BenchSet",
           "suite_sets", "select_sets", "check_methods", "run_suite", "format_markdown", "update_readme",
           "machine_info", "default_meshes_dir", "default_dev_scenes_dir"]
