"""Inference must import and run with torch absent (torch belongs to efem_np.train only)."""

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import importlib.abc, sys

    class NoTorch(importlib.abc.MetaPathFinder):
        # An import hook rather than sys.modules['torch'] = None: scipy probes sys.modules for torch.
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ImportError("torch is hidden for this test")

    sys.meta_path.insert(0, NoTorch())
    import numpy as np
    import efem_np
    from efem_np.config import NetworkConfig
    from efem_np.nn import Decoder, Encoder, random_parameters
    cfg = NetworkConfig.efem_mug()
    p = random_parameters(cfg)
    lat = Encoder(p, cfg)(np.random.default_rng(0).normal(size=(2, 512, 3)))
    sdf, grad = Decoder(p, cfg).sdf_and_grad(lat, np.zeros((2, 10, 3), np.float32))
    assert np.isfinite(sdf).all() and np.isfinite(grad).all()
    assert not any(m == "torch" or m.startswith("torch.") for m in sys.modules)
    import contextlib, io, tempfile
    from efem_np.cli import main
    err = io.StringIO()
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stderr(err):
        code = main(["train", "--category", "mug", "--cache", tmp, "--out", tmp + "/mug.npz"])
    assert code == 2 and "train needs torch: pip install torch --index-url" in err.getvalue(), (code, err.getvalue())
    print("ok")
""")


def test_inference_runs_without_torch():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")
