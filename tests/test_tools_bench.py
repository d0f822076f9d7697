"""The benchmark scripts in tools/ run, and time what they say they time."""

import importlib.util
import json
import pathlib

import pytest

from efem_np import UnknownPriorError, load_prior

TOOLS = pathlib.Path(__file__).resolve().parents[1] / "tools"


def _tool(name):
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_network_times_a_shipped_priors_own_network(tmp_path):
    bench = _tool("bench_network")
    out = tmp_path / "network.json"
    res = bench.main(["--prior", "mug", "--no-torch", "--proposals", "2", "--queries", "2000",
                      "--repeats", "1", "--json", str(out)])
    cfg = load_prior("mug").weights.config
    assert res["config"] == "mug (trained weights)"
    assert res["points"] == cfg.n_points and res["queries"] == 2000
    assert 0 < res["efem_np_decoder_sdf_s"] and 0 < res["efem_np_decoder_grad_s"]
    assert "torch_decoder_grad_s" not in res
    # The FLOP count follows the prior's decoder, not the authors' network of the same name.
    authors = bench.CONFIGS["mug"]()
    assert cfg.decoder_hidden != authors.decoder_hidden
    expected = bench.decoder_flops(cfg, True) * 2000 / res["efem_np_decoder_grad_s"] / 1e9
    assert res["efem_np_decoder_gflops"] == pytest.approx(expected)
    assert json.loads(out.read_text()) == res


def test_bench_network_names_an_unknown_prior():
    with pytest.raises(UnknownPriorError, match="no_such_prior"):
        _tool("bench_network").main(["--prior", "no_such_prior", "--no-torch"])


def test_bench_network_decoder_hidden_times_a_narrower_decoder():
    bench = _tool("bench_network")
    res = bench.main(["--prior", "mug", "--no-torch", "--decoder-hidden", "16", "--proposals", "2",
                      "--queries", "2000", "--repeats", "1"])
    assert res["config"] == "mug network, decoder width 16 (random weights)"
    narrow = bench.decoder_flops(load_prior("mug").weights.config, True)
    assert res["efem_np_decoder_gflops"] * res["efem_np_decoder_grad_s"] * 1e9 / 2000 < narrow
    with pytest.raises(SystemExit):
        bench.main(["--decoder-hidden", "0", "--no-torch"])


def test_bench_train_times_a_narrower_decoder_beside_the_current_network(tmp_path):
    pytest.importorskip("torch")
    out = tmp_path / "train.json"
    assert _tool("bench_train").main(["--widths", "0.25", "--batch", "2", "--queries", "64", "--repeats", "1",
                                      "--threads", "1", "--decoder-hidden", "32", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["version"], r["decoder_hidden"]) for r in rows] == [("current", 128), ("decoder32", 32)]
    assert all(r["iter_s"] > 0 for r in rows)
    with pytest.raises(SystemExit):
        _tool("bench_train").main(["--decoder-hidden", "0"])


def test_trim_codebook_keeps_everything_but_the_cut_clouds(tmp_path):
    import numpy as np

    from efem_np.nn.weights import load_weights
    from efem_np.solver.codebook import load_codebook

    trim = _tool("trim_codebook")
    src = load_prior("mug").weights
    out = tmp_path / "mug-500.npz"
    assert trim.main([str(src.path), str(out), "--points", "500"]) == 0
    a, b = load_weights(src.path), load_weights(out)
    assert a.config == b.config and a.categories == b.categories and a.up_axis == b.up_axis
    for k, v in a.params.items():
        np.testing.assert_array_equal(b.params[k], v)
    ca, cb = load_codebook(a), load_codebook(b)
    np.testing.assert_array_equal(cb["pcl"], ca["pcl"][:, :500])
    for k in ca:
        if k not in ("pcl", "meta"):
            np.testing.assert_array_equal(np.asarray(cb[k]), np.asarray(ca[k]))
    assert cb["meta"]["n_store"] == 500 and cb["meta"]["trimmed_from"] == ca["pcl"].shape[1]
    assert b.training_card["codebook_trimmed"]["to_points"] == 500
    assert out.stat().st_size < 0.5 * src.path.stat().st_size
    # bad requests name the argument; the input is never written over
    with pytest.raises(ValueError, match="`points`"):
        trim.trim_codebook(src.path, tmp_path / "x.npz", ca["pcl"].shape[1] + 1)
    with pytest.raises(ValueError, match="`points`"):
        trim.trim_codebook(src.path, tmp_path / "x.npz", 0)
    with pytest.raises(ValueError, match="another file"):
        trim.trim_codebook(out, out, 100)
    assert trim.main([str(out), str(tmp_path / "y.npz"), "--points", "999999"]) == 2
