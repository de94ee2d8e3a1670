"""A real Dask cluster for the campaign tests: ``dask scheduler`` and ``dask worker``
processes on loopback (tests/conftest.py shares one per session; tests that kill a worker start
their own)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
READY_TIMEOUT_S = 60.0


def child_env() -> dict[str, str]:
    """The processes' environment: this checkout's trace_ocp first, one thread each, and the
    session's cache directories (read at spawn time, after tests/conftest.py set them)."""
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
            "OMP_NUM_THREADS": "1"}


# Every listening socket on loopback and on a free port: even with --no-dashboard the scheduler
# serves HTTP (health, metrics) on :8787 unless told otherwise, and a LocalCluster started
# while that port is taken warns on stderr, which breaks the campaign's one-line contract.
LOOPBACK_HTTP = ("--dashboard-address", "127.0.0.1:0")
# A worker whose scheduler is gone (a test session killed before its teardown) exits after
# this long instead of waiting for it forever.
WORKER_DEATH_TIMEOUT_S = "60"


class DaskProcesses:
    """A scheduler on a free loopback port (--port 0, address read from --scheduler-file) and
    worker processes without nanny (so a SIGKILL really removes a worker), all on loopback."""

    def __init__(self, workdir: Path, n_workers: int) -> None:
        self.workdir = workdir
        self.procs: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []
        sched_file = workdir / "scheduler.json"
        self.scheduler = self._spawn([sys.executable, "-m", "distributed.cli.dask_scheduler",
                                      "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                      *LOOPBACK_HTTP, "--scheduler-file", str(sched_file)],
                                     "scheduler")
        deadline = time.monotonic() + READY_TIMEOUT_S
        while not sched_file.exists() or not sched_file.read_text().strip():
            self._check_alive(deadline)
            time.sleep(0.1)
        self.address = json.loads(sched_file.read_text())["address"]
        for i in range(n_workers):
            self.workers.append(self._spawn(
                [sys.executable, "-m", "distributed.cli.dask_worker", self.address,
                 "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny", "--name", f"w{i}",
                 "--no-dashboard", *LOOPBACK_HTTP, "--death-timeout", WORKER_DEATH_TIMEOUT_S,
                 "--local-directory", str(workdir / f"w{i}")], f"worker{i}"))
        self.wait_for_workers(n_workers)

    def _spawn(self, argv: list[str], name: str) -> subprocess.Popen:
        log = open(self.workdir / f"{name}.log", "wb")  # closed in close()
        proc = subprocess.Popen(argv, cwd=self.workdir, env=child_env(), stdout=log,
                                stderr=subprocess.STDOUT)
        proc.log = log  # type: ignore[attr-defined]
        self.procs.append(proc)
        return proc

    def _check_alive(self, deadline: float) -> None:
        for p in self.procs:
            if p.poll() is not None:
                raise RuntimeError(f"dask process exited early ({p.args[2]}): "
                                   f"{Path(p.log.name).read_text()[-2000:]}")
        if time.monotonic() > deadline:
            raise RuntimeError("dask cluster not ready in time")

    def wait_for_workers(self, n: int) -> None:
        from distributed import Client

        with Client(self.address, timeout="30s") as client:
            client.wait_for_workers(n, timeout=READY_TIMEOUT_S)

    def close(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            p.log.close()
