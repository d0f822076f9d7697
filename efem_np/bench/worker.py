"""One benchmark job in a process of its own: one method on one scene file (`efem_np.bench.runner`
starts one per scene and method).

    python -m efem_np.bench.worker '<job JSON>'

The job is a JSON object:

- ``method``: ``"efem"`` or ``"dbscan"``;
- ``scene``: the scene file (.npz, the scene-file contract);
- ``result``: the result file to write (the result-file contract);
- ``report``: where to write this job's report (JSON);
- ``prior`` (efem): a shipped prior name or a weight file; ``preset`` (efem): settings overriding
  the prior's own preset, or null; ``seed`` (efem);
- ``category`` (dbscan): the label of the clusters; ``setup``: the scene's setup (the DBSCAN
  settings depend on it).

The report holds ``status`` (``"ok"`` or ``"failed"``), ``seconds`` (wall time of the method on the
loaded scene: reading the file, starting Python and importing the libraries are not counted),
``cpu_seconds`` (user + system time of this process over the same span), ``peak_rss_mib`` (the
peak resident memory of this whole process, interpreter and libraries included: see
`_peak_rss_mib`), ``import_rss_mib`` (the same peak just before the method ran),
``n_instances``, ``warnings`` and, on failure, ``error``. The exit code is 0, or 1 when the method
raised (the report says why).
"""

from __future__ import annotations

import json
import sys
import time
import traceback
import warnings

from .._errors import one_line


def _peak_rss_mib() -> float | None:
    """This process's peak resident memory in MiB.

    Linux: ``VmHWM`` of ``/proc/self/status``, the high-water mark of this process's own address
    space. Not `resource.getrusage`'s ``ru_maxrss``: Linux carries the parent's peak over into
    the child at ``exec``, so a child of a large parent would report the parent's size. Elsewhere
    ``ru_maxrss`` (bytes on macOS, KiB otherwise); None where neither exists (Windows).
    """
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except (OSError, ValueError, IndexError):
        pass
    try:
        import resource
    except ImportError:  # Windows
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return float(peak) / (1024.0 * 1024.0 if sys.platform == "darwin" else 1024.0)


def run_job(job: dict) -> dict:
    """Run `job` (see the module docstring) and return its report; writes the result file."""
    import numpy as np  # noqa: F401  (imported before the clock starts, as the method needs it)

    from ..io import read_scene

    method = job["method"]
    if method == "efem":
        from ..segmentation import segment
    elif method == "dbscan":
        from ..evaluation import DBSCANConfig, dbscan_segment, write_baseline_result
    else:
        raise ValueError(f"unknown method {method!r}")
    import open3d  # noqa: F401  (both methods use it; its import is not part of their time)

    scene = read_scene(job["scene"])
    report = {"status": "ok", "import_rss_mib": _peak_rss_mib()}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        wall0, cpu0 = time.perf_counter(), time.process_time()
        if method == "efem":
            seg = segment(scene["points"], scene.get("normals"), priors=(job["prior"],), preset=job.get("preset"),
                          seed=int(job.get("seed", 0)))
            seconds, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
            seg.save(job["result"])
            report["n_instances"] = len(seg)
            report["timings"] = {k: float(v) for k, v in seg.timings.items()}
        else:
            cfg = DBSCANConfig.for_category(job["category"], job.get("setup"), voxel=job.get("voxel"))
            res = dbscan_segment(scene["points"], category=job["category"], config=cfg)
            seconds, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
            write_baseline_result(job["result"], res, config=cfg)
            report["n_instances"] = int(len(res))
    report.update(seconds=seconds, cpu_seconds=cpu, peak_rss_mib=_peak_rss_mib(),
                  warnings=sorted({str(w.message) for w in caught}))
    return report


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    job = json.loads(argv[0])
    try:
        report = run_job(job)
        code = 0
    except Exception as exc:  # noqa: BLE001  (any failure is this scene's result, recorded by the suite)
        report = {"status": "failed", "error": one_line(exc, with_type=True),
                  "traceback": traceback.format_exc(limit=8), "peak_rss_mib": _peak_rss_mib()}
        code = 1
    from ..io import atomic_write

    with atomic_write(job["report"], "w") as f:
        json.dump(report, f, indent=1, sort_keys=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
