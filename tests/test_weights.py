"""The .npz weight format: round trips, atomic writes, and one test per way a file can be wrong."""

import json
import os
import time

import numpy as np
import pytest

from efem_np.config import NetworkConfig
from efem_np.nn.params import parameter_shapes, random_parameters
from efem_np.nn.weights import (SCHEMA_VERSION, WeightFileError, array_digest, load_weights, read_header,
                                save_weights)

SMALL = NetworkConfig(feat_dims=(8, 8, 16, 16, 32, 32, 64), c_dim=32, center_hidden=16, decoder_hidden=32,
                      decoder_blocks=2, n_points=512)


@pytest.fixture
def small_file(tmp_path):
    path = tmp_path / "small.npz"
    save_weights(path, random_parameters(SMALL, seed=1), SMALL, categories=["mug"],
                 extra_arrays={"codebook.latents": np.arange(12.0).reshape(2, 2, 3)})
    return path


def _rewrite(src, dst, *, header=None, arrays=None, drop=()):
    """Copy a weight file, changing header fields / arrays but keeping the old hash."""
    with np.load(src) as npz:
        data = {k: npz[k] for k in npz.files if k not in drop}
    h = json.loads(str(data["__header__"][()]))
    h.update(header or {})
    data.update(arrays or {})
    data["__header__"] = np.array(json.dumps(h))
    np.savez(dst, **data)
    return dst


@pytest.mark.parametrize("cfg", [NetworkConfig.efem_mug(), SMALL], ids=["mug", "small"])
def test_round_trip(tmp_path, cfg):
    params = random_parameters(cfg, seed=3)
    card = {"iterations": np.int64(10), "loss": np.float32(0.5), "data": "synthetic"}
    path = save_weights(tmp_path / "w.npz", params, cfg, categories=("mug", "cup"), up_axis="z",
                        training_card=card)
    t0 = time.perf_counter()
    w = load_weights(path)
    assert time.perf_counter() - t0 < 1.0
    assert w.config == cfg and w.path == path
    assert list(w.params) == list(parameter_shapes(cfg))
    for k, v in params.items():
        assert w.params[k].dtype == np.float32
        np.testing.assert_array_equal(w.params[k], v)
        assert not w.params[k].flags.writeable
    assert w.up_axis == "z" and w.categories == ["mug", "cup"]
    assert w.training_card == {"iterations": 10, "loss": 0.5, "data": "synthetic"}
    assert w.sha256 == array_digest({k: v.astype("<f4") for k, v in params.items()})
    h = read_header(path)
    assert h == w.header and h["schema_version"] == SCHEMA_VERSION and h["extra_arrays"] == []
    assert [p["name"] for p in h["parameters"]] == list(parameter_shapes(cfg))
    assert {p["dtype"] for p in h["parameters"]} == {"<f4"}
    with np.load(path, allow_pickle=False) as npz:  # plain NumPy reads it without pickle
        assert "__header__" in npz.files


def test_float64_loading_and_float64_input(tmp_path):
    params = random_parameters(SMALL, seed=2, dtype=np.float64)
    path = save_weights(tmp_path / "w.npz", params, SMALL, categories=["mug"])
    w32, w64 = load_weights(path), load_weights(path, dtype=np.float64)
    for k, v in params.items():
        assert w32.params[k].dtype == np.float32 and w64.params[k].dtype == np.float64
        np.testing.assert_array_equal(w64.params[k], v.astype(np.float32).astype(np.float64))
    with pytest.raises(ValueError, match="`dtype` must be float32 or float64; got int32"):
        load_weights(path, dtype=np.int32)


def test_extra_arrays_round_trip(tmp_path):
    extra = {"codebook.latents": np.random.default_rng(0).normal(size=(4, 32, 3)),
             "codebook.index": np.arange(4, dtype=np.int32), "codebook.names": np.array(["a", "bcd"])}
    path = save_weights(tmp_path / "w.npz", random_parameters(SMALL), SMALL, categories=["mug"],
                        extra_arrays=extra)
    w = load_weights(path, dtype=np.float64)
    assert set(w.extra) == set(extra)
    assert w.extra["codebook.latents"].dtype == np.float64
    np.testing.assert_array_equal(w.extra["codebook.latents"], extra["codebook.latents"].astype(np.float32))
    assert w.extra["codebook.index"].dtype == np.int32 and list(w.extra["codebook.names"]) == ["a", "bcd"]
    assert all(not a.flags.writeable for a in w.extra.values())
    assert [e["name"] for e in w.header["extra_arrays"]] == list(extra)
    # the extra arrays are covered by the hash
    changed = extra["codebook.latents"].astype(np.float32)
    changed[0, 0, 0] += 1
    bad = _rewrite(path, tmp_path / "bad.npz", arrays={"extra.codebook.latents": changed})
    with pytest.raises(WeightFileError, match="fails its hash check"):
        load_weights(bad)


def test_save_refuses_mismatched_params(tmp_path):
    params = random_parameters(SMALL)
    missing = dict(params)
    del missing["decoder.fc_out.bias"]
    with pytest.raises(ValueError, match=r"missing \['decoder.fc_out.bias'\], unexpected \[\]"):
        save_weights(tmp_path / "w.npz", missing, SMALL, categories=["mug"])
    with pytest.raises(ValueError, match=r"missing \[\], unexpected \['foo'\]"):
        save_weights(tmp_path / "w.npz", {**params, "foo": np.zeros(1)}, SMALL, categories=["mug"])
    wrong = {**params, "decoder.fc_in.bias": np.zeros(5)}
    with pytest.raises(ValueError, match=r"decoder.fc_in.bias: expected \(32,\), got \(5,\)"):
        save_weights(tmp_path / "w.npz", wrong, SMALL, categories=["mug"])
    with pytest.raises(ValueError, match=r"wrong shapes, dtypes or values: decoder.fc_in.bias: 2 values are NaN"):
        save_weights(tmp_path / "w.npz", {**params, "decoder.fc_in.bias": np.r_[np.nan, 1e300, np.zeros(30)]},
                     SMALL, categories=["mug"])
    with pytest.raises(ValueError, match="`extra_arrays` keys must be .* got 'decoder.fc_in.bias'"):
        save_weights(tmp_path / "w.npz", params, SMALL, categories=["mug"],
                     extra_arrays={"decoder.fc_in.bias": np.zeros(32)})
    with pytest.raises(ValueError, match=r"`extra_arrays\['x'\]` must be .* got dtype object"):
        save_weights(tmp_path / "w.npz", params, SMALL, categories=["mug"],
                     extra_arrays={"x": np.array([None])})
    with pytest.raises(ValueError, match="`up_axis` must be one of 'x', 'y', 'z'; got 'up'"):
        save_weights(tmp_path / "w.npz", params, SMALL, categories=["mug"], up_axis="up")
    with pytest.raises(ValueError, match=r"`categories` must be a non-empty list of str \(e.g. \['mug'\]\); got \[\]"):
        save_weights(tmp_path / "w.npz", params, SMALL, categories=[])
    with pytest.raises(ValueError, match="`categories` must be a non-empty list of str .* got 'mug'"):
        save_weights(tmp_path / "w.npz", params, SMALL, categories="mug")
    with pytest.raises(ValueError, match="`training_card` must be JSON-serialisable"):
        save_weights(tmp_path / "w.npz", params, SMALL, categories=["mug"], training_card={"f": object()})
    with pytest.raises(ValueError, match="`training_card` must be JSON-serialisable"):
        save_weights(tmp_path / "w.npz", params, SMALL, categories=["mug"], training_card={"m": float("nan")})
    with pytest.raises(TypeError, match="`config` must be a NetworkConfig; got dict"):
        save_weights(tmp_path / "w.npz", params, SMALL.to_dict(), categories=["mug"])
    assert list(tmp_path.iterdir()) == []


def test_atomic_write(tmp_path, small_file, monkeypatch):
    before = small_file.read_bytes()

    def boom(file, **arrays):
        file.write(b"partial data")
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        save_weights(small_file, random_parameters(SMALL, seed=9), SMALL, categories=["mug"])
    assert small_file.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["small.npz"]
    load_weights(small_file)


def test_overwrite_and_permissions(tmp_path, small_file):
    save_weights(small_file, random_parameters(SMALL, seed=5), SMALL, categories=["cup"])
    assert load_weights(small_file).categories == ["cup"]
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(small_file).st_mode & 0o777 == 0o666 & ~umask


# -- every way a file can be wrong ---------------------------------------------------------------------
def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz does not exist"):
        load_weights(tmp_path / "nope.npz")
    with pytest.raises(WeightFileError, match="is a folder"):
        load_weights(tmp_path)


def test_truncated_file(tmp_path, small_file):
    cut = tmp_path / "cut.npz"
    data = small_file.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(WeightFileError, match=r"cut.npz is truncated or not an .npz weight file"):
        load_weights(cut)
    with pytest.raises(WeightFileError, match=r"cut.npz is truncated or not an .npz weight file"):
        read_header(cut)


def test_not_a_zip(tmp_path):
    for name, content in [("text.npz", b"hello, not a zip file at all"), ("empty.npz", b"")]:
        (tmp_path / name).write_bytes(content)
        with pytest.raises(WeightFileError, match=f"{name} is truncated or not an .npz weight file"):
            load_weights(tmp_path / name)
    np.save(tmp_path / "single.npy", np.zeros(3))
    with pytest.raises(WeightFileError, match=r"single.npy is truncated or not .* single .npy array"):
        load_weights(tmp_path / "single.npy")


def test_no_header(tmp_path, small_file):
    bad = _rewrite(small_file, tmp_path / "bad.npz")
    with np.load(bad) as npz:
        data = {k: npz[k] for k in npz.files if k != "__header__"}
    np.savez(bad, **data)
    with pytest.raises(WeightFileError, match="bad.npz has no '__header__' array"):
        load_weights(bad)


def test_header_not_json(tmp_path, small_file):
    bad = tmp_path / "bad.npz"
    with np.load(small_file) as npz:
        data = {k: npz[k] for k in npz.files}
    np.savez(bad, **{**data, "__header__": np.array("{not json")})
    with pytest.raises(WeightFileError, match="bad.npz: '__header__' is not valid JSON"):
        load_weights(bad)
    np.savez(bad, **{**data, "__header__": np.zeros(3)})
    with pytest.raises(WeightFileError, match="must be a 0-d unicode array holding JSON; got shape"):
        load_weights(bad)


def test_wrong_schema(tmp_path, small_file):
    bad = _rewrite(small_file, tmp_path / "bad.npz", header={"schema": "something.else"})
    with pytest.raises(WeightFileError, match="bad.npz has schema 'something.else'; expected 'efem_np.weights'"):
        read_header(bad)


def test_future_schema_version(tmp_path, small_file):
    bad = _rewrite(small_file, tmp_path / "bad.npz", header={"schema_version": 99})
    with pytest.raises(WeightFileError, match="bad.npz has schema_version 99; this efem_np supports versions 1"):
        load_weights(bad)


def test_hash_mismatch(tmp_path, small_file):
    w = load_weights(small_file)
    changed = np.array(w.params["decoder.fc_in.bias"])
    changed[3] += 1e-3
    bad = _rewrite(small_file, tmp_path / "bad.npz", arrays={"decoder.fc_in.bias": changed})
    with pytest.raises(WeightFileError, match=f"bad.npz fails its hash check: expected sha256 {w.sha256}, "
                                              f"computed [0-9a-f]{{64}}; the file was modified or corrupted"):
        load_weights(bad)
    w2 = load_weights(bad, verify=False)  # verify=False skips only the hash
    assert w2.params["decoder.fc_in.bias"][3] == changed[3]


def test_missing_array(tmp_path, small_file):
    bad = _rewrite(small_file, tmp_path / "bad.npz", drop=("decoder.fc_out.bias", "extra.codebook.latents"))
    with pytest.raises(WeightFileError, match=r"bad.npz lacks the arrays \['decoder.fc_out.bias', "
                                              r"'extra.codebook.latents'\]"):
        load_weights(bad, verify=False)


def test_extra_array(tmp_path, small_file):
    bad = _rewrite(small_file, tmp_path / "bad.npz", arrays={"stray": np.zeros(2), "extra.other": np.zeros(1)})
    with pytest.raises(WeightFileError, match=r"bad.npz has unexpected arrays \['extra.other', 'stray'\]"):
        load_weights(bad, verify=False)


def test_wrong_shape(tmp_path, small_file):
    bad = _rewrite(small_file, tmp_path / "bad.npz", arrays={"decoder.fc_in.weight": np.zeros((32, 3), "f4")})
    with pytest.raises(WeightFileError, match=r"wrong shape or dtype: decoder.fc_in.weight: expected \(32, 65\), "
                                              r"got \(32, 3\)"):
        load_weights(bad, verify=False)
    bad = _rewrite(small_file, tmp_path / "bad.npz", arrays={"decoder.fc_in.bias": np.zeros(32, "f8")})
    with pytest.raises(WeightFileError, match="decoder.fc_in.bias: expected float32, got float64"):
        load_weights(bad, verify=False)


def test_bad_config_key(tmp_path, small_file):
    cfg = {**SMALL.to_dict(), "colour": "red"}
    bad = _rewrite(small_file, tmp_path / "bad.npz", header={"config": cfg})
    with pytest.raises(WeightFileError, match=r"bad.npz has an invalid config: .*unknown keys \['colour'\]"):
        load_weights(bad)
    bad = _rewrite(small_file, tmp_path / "bad.npz", header={"config": {**SMALL.to_dict(), "c_dim": 0}})
    with pytest.raises(WeightFileError, match="bad.npz has an invalid config: .*`c_dim` must be >= 1"):
        load_weights(bad)


def test_bad_up_axis(tmp_path, small_file):
    bad = _rewrite(small_file, tmp_path / "bad.npz", header={"up_axis": "w"})
    with pytest.raises(WeightFileError, match="bad.npz: `up_axis` must be one of 'x', 'y', 'z'; got 'w'"):
        read_header(bad)


def test_empty_categories(tmp_path, small_file):
    bad = _rewrite(small_file, tmp_path / "bad.npz", header={"categories": []})
    with pytest.raises(WeightFileError, match=r"bad.npz: `categories` must be a non-empty list of str"):
        load_weights(bad)


def test_header_lacks_keys(tmp_path, small_file):
    bad = tmp_path / "bad.npz"
    with np.load(small_file) as npz:
        data = {k: npz[k] for k in npz.files}
    h = json.loads(str(data["__header__"][()]))
    del h["sha256"]
    np.savez(bad, **{**data, "__header__": np.array(json.dumps(h))})
    with pytest.raises(WeightFileError, match=r"bad.npz: the header lacks the keys \['sha256'\]"):
        load_weights(bad)
