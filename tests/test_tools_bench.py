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
