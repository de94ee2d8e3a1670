"""Exports are whole files or none (trace_ocp.files): temporary file in the target directory,
rename; a failure leaves no partial file and gives one line naming the flag and the file."""

from __future__ import annotations

import errno
import json
import os
import resource
import signal
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from trace_ocp import cli
from trace_ocp.dataset import load_dataset, write_dataset
from trace_ocp.files import save_figure, write_file, write_files, write_text

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "data" / "trace-doe-4271-seed0.npz"
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
SIZE_LIMIT_BYTES = 16 * 1024


def _full_after(n_bytes: int):
    def writer(fh):
        fh.write(b"x" * n_bytes)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    return writer


def _leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


def test_a_failed_write_leaves_the_old_file_and_no_partial_one(tmp_path):
    target = tmp_path / "d.npz"
    with pytest.raises(ValueError, match=r"--out: cannot write .*d\.npz: No space left"):
        write_file(target, _full_after(1000), flag="--out")
    assert not target.exists() and _leftovers(tmp_path) == []
    target.write_bytes(b"previous")
    with pytest.raises(ValueError, match="No space left"):
        write_file(target, _full_after(10), flag="--out")
    assert target.read_bytes() == b"previous" and _leftovers(tmp_path) == []
    write_text(target, "new", flag="--out")
    assert target.read_text() == "new"
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~_umask()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_csv_and_its_sidecar_are_written_together_or_not_at_all(tmp_path):
    csv, sidecar = tmp_path / "d.csv", tmp_path / "d.csv.json"
    with pytest.raises(ValueError, match="No space left"):
        write_files([(csv, lambda fh: fh.write(b"a,b\n")), (sidecar, _full_after(5))],
                    flag="--out")
    assert not csv.exists() and not sidecar.exists() and _leftovers(tmp_path) == []


def test_a_symlinked_target_keeps_its_link(tmp_path):
    real = tmp_path / "real.json"
    real.write_text("{}")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    write_text(link, '{"a": 1}', flag="--json")
    assert link.is_symlink() and json.loads(real.read_text()) == {"a": 1}


def test_a_directory_target_is_refused_in_one_line(tmp_path):
    with pytest.raises(ValueError, match="it is a directory"):
        write_text(tmp_path, "x", flag="--json")


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
@pytest.mark.parametrize("flag", ["--plot", "--json"])
def test_writing_to_dev_full_fails_in_one_line_and_leaves_the_device(flag, capsys):
    """`--plot /dev/full` used to write /dev/full.png instead (matplotlib appended a suffix)."""
    assert cli.main(["fly", flag, "/dev/full"]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{flag}: cannot write /dev/full: No space left" in err
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)
    assert not Path("/dev/full.png").exists()


def test_plot_goes_exactly_where_asked(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure()
    out = save_figure(fig, tmp_path / "no_suffix", flag="--plot")
    plt.close(fig)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["no_suffix"]


def _size_limited() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (SIZE_LIMIT_BYTES, SIZE_LIMIT_BYTES))


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_export_on_a_full_file_system_leaves_nothing(tmp_path, suffix):
    """A real write failure from the kernel (RLIMIT_FSIZE: EFBIG) while exporting the committed
    data set: one line, and no truncated .npz or empty .csv is left behind."""
    out = tmp_path / f"d{suffix}"
    code = ("import sys\nfrom trace_ocp.dataset import load_dataset, write_dataset\n"
            "arrays, provenance = load_dataset(sys.argv[1])\n"
            "try:\n    write_dataset(arrays, provenance, sys.argv[2])\n"
            "except ValueError as exc:\n    print(exc, file=sys.stderr)\n    sys.exit(2)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(COMMITTED), str(out)], cwd=ROOT,
                          env=ENV, capture_output=True, text=True, timeout=300, check=False,
                          preexec_fn=_size_limited)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and f"--out: cannot write {out}" in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.parametrize("numba_cache", ["warm", pytest.param("cold", marks=pytest.mark.slow)])
def test_fly_json_on_a_full_file_system_leaves_nothing(tmp_path, numba_cache):
    """Cold: numba compiles the kernels and cannot write its cache either; that must not
    become a traceback (trace_ocp.jitcache)."""
    out = tmp_path / "out" / "fly.json"
    out.parent.mkdir()
    env = dict(ENV)
    if numba_cache == "cold":
        env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba")
    proc = subprocess.run([sys.executable, "-m", "trace_ocp", "fly", "--json", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600,
                          check=False, preexec_fn=_size_limited)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "--json: cannot write" in proc.stderr, proc.stderr
    assert sorted(p.name for p in out.parent.iterdir()) == []


def test_load_dataset_on_damaged_files_names_the_file(tmp_path):
    raw = COMMITTED.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match=r"path: .*truncated\.npz is not a trace-ocp data set"):
        load_dataset(truncated)
    rng = np.random.default_rng(0)
    refused = 0
    for k in range(40):  # garbage inside compressed members: zlib errors, bad CRCs
        damaged = bytearray(raw)
        start = int(rng.integers(1000, len(raw) - 2000))
        damaged[start:start + 64] = rng.integers(0, 256, 64, dtype=np.uint8).tobytes()
        path = tmp_path / f"damaged{k}.npz"
        path.write_bytes(bytes(damaged))
        try:
            load_dataset(path)  # intact where the damage missed the data
        except ValueError as exc:
            assert str(path) in str(exc) and "\n" not in str(exc)
            refused += 1
    assert refused > 0


def test_write_dataset_round_trip_through_the_atomic_writer(tmp_path):
    arrays, provenance = load_dataset(COMMITTED)
    for suffix in (".npz", ".csv"):
        out = tmp_path / f"again{suffix}"
        write_dataset(arrays, provenance, out)
        again, prov = load_dataset(out)
        assert prov["data_sha256"] == provenance["data_sha256"]
        np.testing.assert_array_equal(again["features"], arrays["features"])
    assert _leftovers(tmp_path) == []
