"""Benchmark of the shape-prior network: efem_np (NumPy + Numba) against its torch twin on the CPU.

Needs torch (the `train` extra) for the comparison; without it only efem_np is timed.

    python tools/bench_network.py                 # the authors' mug configuration
    python tools/bench_network.py --config chair  # with VN attention, N_O = 1024
    python tools/bench_network.py --json out.json
    python tools/bench_network.py --prior mug --no-torch   # the shipped mug prior's network and weights
    python tools/bench_network.py --prior mug --no-torch --decoder-hidden 64   # a narrower decoder

Measures, in one run and with the same random weights:
- the machine's float32 GEMM peak (NumPy, a large square matmul), the yardstick for GFLOP/s;
- the encoder: `--proposals` clouds of N_O points (30 × 512 for the mug prior), as one E-step batch;
- the decoder at `--queries` points (1M) spread over the proposals: the SDF alone (what the
  screened E-step's representatives and the rejection meshes run), and with its gradient.

Each timing is the best of `--repeats` after one warm-up (Numba compiles on first use). GFLOP/s
of the decoder counts the FLOPs each implementation actually executes: efem_np collapses the
513-wide first layer to a per-shape 3 × H matrix, so it executes fewer FLOPs per query than torch
for the same result; the speed ratio is the fair comparison, the GFLOP/s the efficiency.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from efem_np.config import NetworkConfig  # noqa: E402
from efem_np.nn import Decoder, Encoder, Latent, random_parameters  # noqa: E402

CONFIGS = {"mug": NetworkConfig.efem_mug, "chair": NetworkConfig.efem_chair, "kitchen": NetworkConfig.efem_kitchen}


def best_time(fn, repeats):
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def sgemm_peak(repeats):
    n = 4096
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n), dtype=np.float32)
    b = rng.standard_normal((n, n), dtype=np.float32)
    out = np.empty((n, n), np.float32)
    t = best_time(lambda: np.matmul(a, b, out=out), repeats)
    return 2 * n ** 3 / t / 1e9


def decoder_flops(cfg, ours):
    """FLOPs per query of SDF + gradient (multiply-adds × 2), executed by each implementation."""
    h, c, blocks = cfg.decoder_hidden, cfg.c_dim, cfg.decoder_blocks
    mlp = blocks * 2 * 2 * h * h + 2 * h                   # ResNet blocks + fc_out, forward
    back = blocks * 2 * 2 * h * h + 2 * h                  # the same matmuls transposed
    if ours:
        first = 2 * 3 * h + 2 * 3 * c                      # q·A per shape (+ ⟨z, q⟩ is folded into A)
        return mlp + back + 2 * first
    first = 2 * (2 * c + 1) * h + 2 * 3 * c                # ⟨z_so3, q⟩ then the 513-wide fc_in
    return mlp + back + 2 * first


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", choices=sorted(CONFIGS), default="mug")
    ap.add_argument("--proposals", type=int, default=30)
    ap.add_argument("--queries", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--no-torch", action="store_true", help="time efem_np only")
    ap.add_argument("--prior", help="a shipped prior's name or a weight file: its network and trained weights "
                                    "instead of random weights in the --config network")
    ap.add_argument("--decoder-hidden", type=int, metavar="H",
                    help="the same network with a decoder of width H, random weights (what a narrower prior would cost)")
    ap.add_argument("--json", type=Path, help="also write the figures to this file")
    args = ap.parse_args(argv)

    if args.prior:
        from efem_np.prior import load_prior

        weights = load_prior(args.prior).weights
        cfg, params, name = weights.config, weights.params, f"{args.prior} (trained weights)"
    else:
        cfg = CONFIGS[args.config]()
        params, name = random_parameters(cfg, seed=0, dtype=np.float32), f"{args.config} (random weights)"
    if args.decoder_hidden is not None:
        if args.decoder_hidden < 1:
            ap.error(f"--decoder-hidden must be a positive width; got {args.decoder_hidden}")
        cfg = cfg.replace(decoder_hidden=args.decoder_hidden)
        params = random_parameters(cfg, seed=0, dtype=np.float32)
        name = f"{name.split(' (')[0]} network, decoder width {args.decoder_hidden} (random weights)"
    rng = np.random.default_rng(1)
    b = args.proposals
    pts = (rng.normal(size=(b, cfg.n_points, 3)) * [0.04, 0.03, 0.05] + rng.normal(size=(b, 1, 3))).astype(np.float32)
    m = args.queries // b
    enc, dec = Encoder(params, cfg), Decoder(params, cfg)
    lat = enc(pts)
    queries = (lat.center[:, None] + rng.normal(size=(b, m, 3)) * 0.05).astype(np.float32)

    peak = sgemm_peak(args.repeats)
    res = {"config": name, "proposals": b, "points": cfg.n_points, "queries": b * m,
           "machine": f"{platform.machine()}, {os.cpu_count()} logical CPUs", "threads": args.threads,
           "numpy": np.__version__, "sgemm_peak_gflops": peak}
    res["efem_np_encoder_s"] = best_time(lambda: enc(pts), args.repeats)
    res["efem_np_decoder_sdf_s"] = best_time(lambda: dec.sdf(lat, queries), args.repeats)
    res["efem_np_decoder_grad_s"] = best_time(lambda: dec.sdf_and_grad(lat, queries), args.repeats)
    res["efem_np_decoder_gflops"] = decoder_flops(cfg, True) * b * m / res["efem_np_decoder_grad_s"] / 1e9

    if not args.no_torch:
        try:
            import torch
        except ImportError:
            print("torch is not installed: timing efem_np only (pip install torch==2.13.0)", file=sys.stderr)
        else:
            from efem_np.train.model import ShapePriorNet

            torch.set_num_threads(args.threads)
            model = ShapePriorNet.from_numpy(params, cfg).eval().requires_grad_(False)
            pts_t = torch.from_numpy(pts)
            lat_t = [torch.from_numpy(np.ascontiguousarray(a)) for a in (lat.z_so3, lat.z_inv, lat.scale, lat.center)]
            x_t = torch.from_numpy(queries)
            chunk = max(1, 200_000 // m)   # proposals per torch call, ~200k queries (memory)

            def torch_encode():
                with torch.no_grad():
                    model.encode(pts_t)

            def torch_decode_grad():
                for s in range(0, b, chunk):
                    x = x_t[s:s + chunk].clone().requires_grad_(True)
                    sdf = model.decode(*(a[s:s + chunk] for a in lat_t), x)
                    torch.autograd.grad(sdf.sum(), x)

            res["torch"] = torch.__version__
            res["torch_encoder_s"] = best_time(torch_encode, args.repeats)
            res["torch_decoder_grad_s"] = best_time(torch_decode_grad, args.repeats)
            res["torch_decoder_gflops"] = decoder_flops(cfg, False) * b * m / res["torch_decoder_grad_s"] / 1e9
            res["encoder_speedup"] = res["torch_encoder_s"] / res["efem_np_encoder_s"]
            res["decoder_speedup"] = res["torch_decoder_grad_s"] / res["efem_np_decoder_grad_s"]

    print(f"{name} on {res['machine']}, {args.threads} threads; sgemm peak {peak:.0f} GFLOP/s")
    print(f"{'':34s}{'efem_np':>10s}{'torch':>10s}{'speed-up':>10s}")
    t_enc, t_dec = res.get("torch_encoder_s"), res.get("torch_decoder_grad_s")
    fmt = lambda v: f"{v:10.3f}" if v is not None else f"{'-':>10s}"  # noqa: E731
    sp = lambda k: f"{res[k]:9.2f}x" if k in res else f"{'-':>10s}"  # noqa: E731
    print(f"{'encoder ' + f'{b} x {cfg.n_points} pts (s)':34s}{fmt(res['efem_np_encoder_s'])}{fmt(t_enc)}{sp('encoder_speedup')}")
    print(f"{'decoder SDF ' + f'{b * m / 1e6:.1f}M queries (s)':34s}{fmt(res['efem_np_decoder_sdf_s'])}{fmt(None)}{fmt(None)}")
    print(f"{'decoder+grad ' + f'{b * m / 1e6:.1f}M queries (s)':34s}{fmt(res['efem_np_decoder_grad_s'])}{fmt(t_dec)}{sp('decoder_speedup')}")
    g_t = res.get("torch_decoder_gflops")
    print(f"{'decoder+grad GFLOP/s executed':34s}{res['efem_np_decoder_gflops']:10.0f}"
          f"{(f'{g_t:10.0f}' if g_t else f'{chr(45):>10s}')}")
    print(f"{'  as % of sgemm peak':34s}{100 * res['efem_np_decoder_gflops'] / peak:9.0f}%"
          f"{(f'{100 * g_t / peak:9.0f}%' if g_t else f'{chr(45):>10s}')}")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main()
