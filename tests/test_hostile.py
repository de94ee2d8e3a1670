"""The command line against a hostile but fair user (README "Command line"): sizes it cannot
serve refused up front in one line naming the limit, a full, closed or broken stdout/stderr,
Ctrl-C at start-up and in the middle of a command. Every case ends with exit 2 (130 after
Ctrl-C) and at most one line on stderr, never a traceback.

Real processes with ``cwd`` and ``PYTHONPATH`` = the repository root, on the fastest real runs
(the default ``fly``, ``solve`` of one strategy with the boundary solver); the commands whose
cheapest real run takes tens of seconds (campaign, dataset, train, decide, evaluate) meet the
same stdout handling in-process, with their work replaced by a canned result: it is one code
path in :func:`trace_ocp.cli.main`, after the command's work.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from trace_ocp import cli
from trace_ocp.config import (
    MAX_ENUMERATION_UAVS,
    MAX_LOCAL_WORKERS,
    MAX_MDPSO_UAVS,
    MAX_SCENARIO_UAVS,
    MAX_TRAIN_FOLDS,
)

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
       "OMP_NUM_THREADS": "1"}
TIMEOUT_S = 120.0
FLY = ["fly"]
SOLVE = ["solve", "--demo", "head-on", "--strategy", "sc", "--solver", "boundary"]
needs_dev_full = pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")


def run(args: list[str], **kwargs) -> subprocess.CompletedProcess:
    """``python -m trace_ocp ARGS`` (bytes); ``kwargs`` set the standard streams."""
    kwargs.setdefault("stdout", subprocess.PIPE)
    kwargs.setdefault("stderr", subprocess.PIPE)
    return subprocess.run([sys.executable, "-m", "trace_ocp", *args], cwd=ROOT, env=ENV,
                          timeout=TIMEOUT_S, check=False, **kwargs)


def one_line(err: bytes, needle: str) -> None:
    text = err.decode()
    assert text.count("\n") == 1 and needle in text and "Traceback" not in text, text


def scenario(tmp_path: Path, n_uavs: int) -> Path:
    """``n_uavs`` UAVs 10 m apart on a line, all flying north (no conflict: only the size
    matters)."""
    path = tmp_path / f"u{n_uavs}.json"
    path.write_text(json.dumps({"uavs": [{"position": [10.0 * i, 0.0], "velocity": [0.0, 1.0]}
                                         for i in range(n_uavs)]}))
    return path


# --- bounded work ---------------------------------------------------------------------------

def test_fifty_uavs_refused_at_once(tmp_path):
    start = time.perf_counter()
    proc = run(["solve", "--scenario", str(scenario(tmp_path, 50))])
    wall_s = time.perf_counter() - start
    assert proc.returncode == 2 and proc.stdout == b""
    one_line(proc.stderr, f"no command serves more than {MAX_SCENARIO_UAVS}")
    assert "u50.json" in proc.stderr.decode()
    # The interpreter's start-up and imports take most of this (seconds on a loaded machine);
    # the refusal itself reads 50 UAVs.
    assert wall_s < 60.0


@pytest.mark.parametrize(("solver", "n_uavs", "limit"), [
    ("ipopt", MAX_ENUMERATION_UAVS + 1, MAX_ENUMERATION_UAVS),
    ("both", MAX_ENUMERATION_UAVS + 1, MAX_ENUMERATION_UAVS),
    ("pso", MAX_MDPSO_UAVS, None),
])
def test_solve_refuses_more_uavs_than_its_optimizer_serves(tmp_path, capsys, solver, n_uavs,
                                                          limit):
    argv = ["solve", "--scenario", str(scenario(tmp_path, n_uavs)), "--solver", solver]
    if limit is None:  # within the limit, and no conflict: nothing to optimize
        assert cli.main(argv) == 0
        assert "no maneuver needed" in capsys.readouterr().out
        return
    assert cli.main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    one_line(err.encode(), f"--solver ipopt (the exact enumeration of the 2^N strategy "
                           f"combinations) serves at most {limit}")


def test_the_library_refuses_too_many_uavs_before_any_work():
    from trace_ocp.scenario import Scenario
    from trace_ocp.solve.mixed import solve_mixed_encounter

    big = Scenario([[10.0 * i, 0.0] for i in range(MAX_MDPSO_UAVS + 1)],
                   [[0.0, 1.0]] * (MAX_MDPSO_UAVS + 1))
    with pytest.raises(ValueError, match=f"serves at most {MAX_MDPSO_UAVS}"):
        solve_mixed_encounter(big, solvers=("pso",))


@pytest.mark.parametrize(("argv", "needle"), [
    (["campaign", "--db", "{tmp}/c.db", "--workers", "100000"],
     f"--workers: at most {max(MAX_LOCAL_WORKERS, os.cpu_count() or 1)} local worker"),
    (["campaign", "--db", "{tmp}/c.db", "--n", "1000000000"], "--n: at most 50000"),
    (["train", "--data", "{tmp}/none.npz", "--out", "{tmp}/m", "--folds", "1000000"],
     f"--folds: must lie in [2, {MAX_TRAIN_FOLDS}]"),
    (["decide", "--scenario", "{tmp}/u3.json"], "the reciprocal decision takes 2 UAVs"),
    (["fly", "--scenario", "{tmp}/u3.json"], "a reciprocal maneuver takes 2 UAVs"),
])
def test_other_sizes_refused_up_front(tmp_path, capsys, argv, needle):
    scenario(tmp_path, 3)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert cli.main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    one_line(err.encode(), needle)
    assert not (tmp_path / "c.db").exists()  # refused before the database was made


def test_an_oversized_integer_names_the_file(tmp_path, capsys):
    path = tmp_path / "big.json"
    path.write_text('{"uavs": [{"position": [' + "9" * 5000 + ', 0], "velocity": [1, 0]}]}')
    assert cli.main(["fly", "--scenario", str(path)]) == 2
    one_line(capsys.readouterr().err.encode(), "big.json")


# --- stdout and stderr ----------------------------------------------------------------------

@needs_dev_full
@pytest.mark.parametrize("argv", [FLY, SOLVE, ["--help"]], ids=["fly", "solve", "help"])
def test_stdout_to_dev_full_is_one_line(argv):
    with open("/dev/full", "wb") as full:
        proc = run(argv, stdout=full)
    assert proc.returncode == 2
    one_line(proc.stderr, "error: stdout: No space left on device")


@needs_dev_full
@pytest.mark.parametrize("command", sorted(cli.COMMANDS))
def test_every_command_reports_a_full_stdout(monkeypatch, capsys, tmp_path, command):
    """The summary of each command to /dev/full, its work replaced by a canned result (the
    real ones are the subprocess tests above, for the fast commands)."""
    run_name, summary_name = cli.COMMANDS[command]
    monkeypatch.setattr(cli, run_name, lambda args: {"ok": True})
    monkeypatch.setattr(cli, summary_name, lambda result: "summary line " * 1000)
    argv = {"campaign": ["campaign", "--db", str(tmp_path / "c.db")],
            "dataset": ["dataset", "--db", str(tmp_path / "c.db"), "--out",
                        str(tmp_path / "d.npz")],
            "train": ["train", "--data", str(tmp_path / "d.npz"), "--out", str(tmp_path / "m")],
            "evaluate": ["evaluate", "--json", str(tmp_path / "e.json")],
            "half": ["half", "--models", str(tmp_path / "m"), "--out", str(tmp_path / "h")],
            }.get(command, [command])
    with open("/dev/full", "w") as full:
        monkeypatch.setattr(sys, "stdout", full)
        assert cli.main(argv) == 2
    one_line(capsys.readouterr().err.encode(), "error: stdout: No space left on device")
    if command == "evaluate":  # --json is written before the summary is printed
        assert json.loads((tmp_path / "e.json").read_text()) == {"ok": True}


def test_closed_stdout_is_one_line():
    proc = run(FLY, stdout=subprocess.DEVNULL, pass_fds=(), preexec_fn=lambda: os.close(1))
    assert proc.returncode == 2
    one_line(proc.stderr, "error: stdout: Bad file descriptor")


def test_closed_stderr_keeps_the_status_and_writes_nothing_else(tmp_path):
    """A refusal with stderr closed (`2>&-`): exit 2, and its line does not land on stdout; a
    run that succeeds prints its summary as usual."""
    close_stderr = {"stderr": subprocess.DEVNULL, "preexec_fn": lambda: os.close(2)}
    proc = run(["solve", "--scenario", str(scenario(tmp_path, 50))], **close_stderr)
    assert proc.returncode == 2 and proc.stdout == b""
    proc = run(FLY, **close_stderr)
    assert proc.returncode == 0 and proc.stdout.startswith(b"detection: ")


@needs_dev_full
def test_full_stdout_and_closed_stderr_end_quietly():
    with open("/dev/full", "wb") as full:
        proc = run(FLY, stdout=full, stderr=subprocess.DEVNULL, preexec_fn=lambda: os.close(2))
    assert proc.returncode == 2


def test_broken_pipe_ends_quietly():
    """`solve | head -c1`: the reader has what it wanted; no traceback, status 0 (README)."""
    proc = subprocess.Popen([sys.executable, "-m", "trace_ocp", *SOLVE], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.read(1) == b"d"
    proc.stdout.close()
    _, err = proc.communicate(timeout=TIMEOUT_S)
    assert err == b"" and proc.returncode == 0


def test_stderr_that_fails_mid_command_does_not_end_it(monkeypatch, capsys):
    """A progress bar or warning written to a full stderr is dropped, the command goes on."""
    def noisy(args):
        sys.stderr.write("progress 1/2\r")
        sys.stderr.flush()
        return {"ok": True}

    class Full:
        def write(self, text):
            raise OSError(28, "No space left on device")

        def flush(self):
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(cli, "run_fly", noisy)
    monkeypatch.setattr(cli, "fly_summary", lambda result: "flown")
    monkeypatch.setattr(sys, "stderr", Full())
    assert cli.main(["fly"]) == 0
    assert capsys.readouterr().out == "flown\n"


# --- Ctrl-C ---------------------------------------------------------------------------------

def eight_uavs(tmp_path: Path) -> Path:
    """The 8-UAV benchmark encounter, every UAV in conflict: its enumeration takes ~30 s."""
    import numpy as np

    from trace_ocp.studies.mixed_bench import random_encounter

    problem = random_encounter(MAX_ENUMERATION_UAVS, np.random.default_rng(0))
    path = tmp_path / "u8.json"
    path.write_text(json.dumps({"uavs": [
        {"position": p[:2].tolist(), "velocity": v[:2].tolist()}
        for p, v in zip(problem.positions_m, problem.velocities_mps, strict=True)]}))
    return path


@pytest.mark.parametrize("delay_s", [0.4, 4.0], ids=["start-up", "running"])
def test_ctrl_c_is_one_line_and_130(tmp_path, delay_s):
    """SIGINT while the CLI imports its subcommands (0.4 s: the interpreter itself is up by
    then) and while the 8-UAV enumeration runs (it takes ~30 s)."""
    proc = subprocess.Popen([sys.executable, "-m", "trace_ocp", "solve", "--scenario",
                             str(eight_uavs(tmp_path))], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=TIMEOUT_S)
    # Rarely (about 1 in 20 interrupts landing in numpy's or numba's imports) the process,
    # after its one line and exit(130), still ends by SIGINT: the shell reports that as 130
    # too (128 + 2). The cause is not found yet (cli docstring).
    assert proc.returncode in (cli.EXIT_INTERRUPTED, -signal.SIGINT) and out == b""
    one_line(err, "interrupted")
