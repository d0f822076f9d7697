"""The command line: `info` runs, every subcommand answers --help, bad usage is one line + exit 2."""

from __future__ import annotations

import argparse
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from efem_np import __version__, cli

REPO = Path(__file__).resolve().parents[1]


def _subcommands() -> list[str]:
    """Every subcommand the parser declares, so a new one is covered without editing this file."""
    parser = cli._build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(action.choices)


def _run(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "efem_np", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def test_python_m_efem_np_info():
    res = _run("info")
    assert res.returncode == 0, res.stderr
    assert f"efem_np {__version__}" in res.stdout
    for name in ("numpy", "scipy", "numba", "scikit-image", "trimesh", "open3d", "torch",
                 "CPU threads", "shipped priors"):
        assert name in res.stdout
    assert "Traceback" not in res.stderr


def test_console_script_info():
    script = Path(sys.executable).parent / ("efem-np.exe" if sys.platform == "win32" else "efem-np")
    if not script.exists():
        try:
            metadata.distribution("efem_np")
        except metadata.PackageNotFoundError:
            pytest.skip("efem_np is not installed in this environment, so there is no efem-np "
                        "script (pip install . to test it)")
        pytest.fail(f"efem_np is installed but its console script {script} is missing")
    res = subprocess.run([str(script), "info"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"efem_np {__version__}" in res.stdout


@pytest.mark.parametrize("command", [[]] + [[name] for name in _subcommands()],
                         ids=lambda c: " ".join(c) or "efem-np")
def test_help(command, capsys):
    assert cli.main([*command, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: {' '.join(['efem-np', *command])}")


def test_help_in_subprocess():
    res = _run("info", "--help")
    assert res.returncode == 0
    assert res.stdout.startswith("usage: efem-np info")


def _assert_one_line_error(stderr: str) -> None:
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("efem-np: error: ")
    assert "Traceback" not in stderr


def test_bad_subcommand_exits_2_with_one_line():
    res = _run("no-such-command")
    assert res.returncode == 2
    assert res.stdout == ""
    _assert_one_line_error(res.stderr)
    assert "no-such-command" in res.stderr and "info" in res.stderr


@pytest.mark.parametrize("argv", [[], ["info", "--no-such-option"], ["--no-such-option"]],
                         ids=["no command", "bad subcommand option", "bad global option"])
def test_bad_usage_exits_2_with_one_line(argv, capsys):
    assert cli.main(argv) == 2
    _assert_one_line_error(capsys.readouterr().err)


def test_value_error_from_a_subcommand_is_one_line(monkeypatch, capsys):
    def reject(args):
        raise ValueError("The parameter `points` must be (N, 3);\ngot (5, 2)")

    monkeypatch.setattr(cli, "_cmd_info", reject)
    assert cli.main(["info"]) == 2
    err = capsys.readouterr().err
    _assert_one_line_error(err)
    assert err == "efem-np: error: The parameter `points` must be (N, 3); got (5, 2)\n"
    with pytest.raises(ValueError, match="must be"):
        cli.main(["--traceback", "info"])


def test_info_without_priors(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr("efem_np._resources.shipped_weights_dir", lambda: tmp_path)
    assert cli.main(["info"]) == 0
    assert "no shipped priors yet" in capsys.readouterr().out


def test_info_lists_priors_and_reports_a_broken_file(monkeypatch, tmp_path, capsys):
    from efem_np.config import NetworkConfig
    from efem_np.nn.params import random_parameters
    from efem_np.nn.weights import save_weights

    cfg = NetworkConfig(feat_dims=(8, 8, 16, 16, 32, 64, 128), c_dim=64, center_hidden=32,
                        decoder_hidden=64)
    card = {"data": "procedural mugs", "iterations": 20000, "time_h": 3.14159,
            "metrics": {"chamfer_l1": 0.0123456, "iou": 0.81}}
    save_weights(tmp_path / "mug.npz", random_parameters(cfg), cfg, categories=["mug"],
                 up_axis="z", training_card=card)
    (tmp_path / "broken.npz").write_bytes(b"not a zip file")
    monkeypatch.setattr("efem_np._resources.shipped_weights_dir", lambda: tmp_path)

    assert cli.main(["info"]) == 0
    out = capsys.readouterr().out
    # one line per prior by default
    assert "broken.npz: error: " in out
    assert "  mug: mug; up z; N_O 512, c_dim 64; iterations 20000\n" in out
    assert "time_h" not in out and out.rstrip().endswith("iterations 20000")
    assert cli.main(["info", "--cards"]) == 0
    out = capsys.readouterr().out
    assert "broken.npz: error: " in out
    assert "mug: categories mug, up axis z" in out
    assert "iterations=20000" in out and "time_h=3.142" in out
    assert "chamfer_l1=0.01235" in out and "iou=0.81" in out


def test_train_without_torch_exits_2_with_the_install_line(monkeypatch, tmp_path, capsys):
    import efem_np._extras as extras

    monkeypatch.setattr(extras, "available", lambda module: module != "torch")
    code = cli.main(["train", "--category", "mug", "--cache", str(tmp_path), "--out", str(tmp_path / "m.npz")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("efem-np: error: efem-np train needs torch: pip install torch --index-url") and \
        "efem_np[train]" in err


def test_closed_stdout_is_not_a_traceback():
    """`efem-np info | head` where the reader is gone before the first write: a quiet stop."""
    proc = subprocess.Popen([sys.executable, "-m", "efem_np", "info"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # no reader left: the first write raises BrokenPipeError in the child
    with proc.stderr:
        err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
