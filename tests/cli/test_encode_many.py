"""`animkit encode` with many inputs: run_encode_many's exit status, summary table and outputs.

``run_encode_many`` is called through a stand-in click command decorated like the real encode
command (``reports_errors``), so a user's mistake shows as one line and exit status 2.
"""

import sys

import click
import numpy as np
import pytest
from click.testing import CliRunner

from animkit import cache
from animkit_cli.common import reports_errors
from animkit_cli.encode_many import run_encode_many

from ..cache.test_parallel import write_bad_shots, write_shots


@click.command()
@click.argument("inputs", nargs=-1)
@click.option("-o", "--output")
@click.option("--workers", type=int, default=1)
@click.option("--scheduler", default=None)
@click.option("--bits", type=int, default=None)
@reports_errors
def encode(inputs, output, workers, scheduler, bits):
    status = run_encode_many(inputs, output, workers=workers, scheduler=scheduler, quiet=True, bits=bits,
                             keyframe_interval=8, max_error=None, level=None, normals=None, uvs=None)
    raise SystemExit(status)


def serial_file_bytes(npz, path):
    data = np.load(npz)
    cache.encode(path, data["positions"], data["faces"], keyframe_interval=8)
    return path.read_bytes()


def test_one_bad_input_exits_1_and_is_named_in_the_summary(tmp_path):
    good = write_shots(tmp_path, 2)
    garbage, infinite = write_bad_shots(tmp_path)
    out = tmp_path / "out"  # created by the command
    result = CliRunner().invoke(encode, [str(tmp_path / "*.npz"), "-o", str(out), "--workers", "2"])
    assert result.exit_code == 1, result.output
    lines = result.output.splitlines()
    assert any(line.startswith("FAILED") and "garbage.npz" in line for line in lines)
    assert any(line.startswith("FAILED") and "infinite.npz" in line and "frame 7, vertex 3" in line
               for line in lines)
    assert lines[-1].startswith("2 succeeded, 2 failed")
    for npz in good:
        assert (out / f"{npz.stem}.akc").read_bytes() == serial_file_bytes(npz, tmp_path / "ref.akc")
    assert sorted(p.name for p in out.iterdir()) == ["shot0.akc", "shot1.akc"]


def test_all_good_exits_0(tmp_path):
    good = write_shots(tmp_path, 2)
    result = CliRunner().invoke(encode, [str(p) for p in good] + ["-o", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert result.output.splitlines()[-1].startswith("2 succeeded, 0 failed")


def test_scheduler_address_sends_the_work_to_dask(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    good = write_shots(tmp_path, 2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        result = CliRunner().invoke(encode, [str(p) for p in good] + [
            "-o", str(tmp_path / "out"), "--scheduler", cluster.scheduler_address])
    assert result.exit_code == 0, result.output
    for npz in good:
        assert (tmp_path / "out" / f"{npz.stem}.akc").read_bytes() == serial_file_bytes(npz, tmp_path / "r.akc")


def test_without_dask_scheduler_is_a_one_line_error_with_the_install_command(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # makes the import fail
    good = write_shots(tmp_path, 2)
    result = CliRunner().invoke(encode, [str(p) for p in good] + [
        "-o", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:8786"])
    assert result.exit_code == 2
    assert "pip install 'animkit[dask]'" in result.output
    assert "Traceback" not in result.output


def test_a_glob_matching_nothing_is_a_user_error(tmp_path):
    result = CliRunner().invoke(encode, [str(tmp_path / "*.npz"), "-o", str(tmp_path / "out")])
    assert result.exit_code == 2
    assert "matches no file" in result.output


def test_bad_codec_option_values_fail_every_job_clearly(tmp_path):
    good = write_shots(tmp_path, 2)
    result = CliRunner().invoke(encode, [str(p) for p in good] + ["-o", str(tmp_path / "out"), "--bits", "40"])
    assert result.exit_code == 1
    assert result.output.count("bits: expected an integer from 1 to 16") == 2


def test_one_input_to_an_akc_file_with_workers_encodes_its_groups_in_parallel(tmp_path):
    (npz,) = write_shots(tmp_path, 1)
    out = tmp_path / "single.akc"
    result = CliRunner().invoke(encode, [str(npz), "-o", str(out), "--workers", "2"])
    assert result.exit_code == 0, result.output
    assert out.is_file() and out.read_bytes() == serial_file_bytes(npz, tmp_path / "ref.akc")
