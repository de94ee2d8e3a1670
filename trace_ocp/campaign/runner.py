"""The labelled data set (§3.2, §3.5, Table 3): a resumable DoE campaign on Dask.

:func:`run_campaign` samples the DoE (:func:`trace_ocp.doe.sample_encounters`), optimizes SC and
DC for every encounter on a Dask cluster (:func:`solve_one`, one task per encounter), labels it
by constrained dominance (:mod:`trace_ocp.labels`) and stores it (:mod:`.store`).

Work distribution. The driver is the only process that touches the database. It keeps a bounded
window of tasks in flight (``max_in_flight``) and writes each finished encounter in its own
transaction as soon as ``distributed.as_completed`` yields it, then submits the next one. Tasks
carry everything they need (states, seed, solver, config), so workers need no database and no
shared file system, only the same ``trace_ocp`` source (checked: every result carries the
worker's :func:`.store.code_version`, and a mismatch stops the run).

First sight. With ``t_col_range_s`` the DoE's rows reach d_col at their own t_col
(:func:`trace_ocp.doe.sample_encounters`), and each encounter is labelled with
:func:`first_sight_config`: the campaign's config on the horizon
:meth:`~trace_ocp.config.TraceConfig.for_t_col` gives its t_col (unchanged up to
``t_col_doe_s``, so the fixed DoE is labelled as before, bit for bit). The range is an identity
key; a database from before it has its config's fixed t_col.

Determinism and resume. The PSO seed of encounter i is :func:`.store.pso_seed` (campaign seed,
i), so a result does not depend on which worker ran it or when. A rerun of the same command
opens the database, checks that it is the same campaign (:data:`IDENTITY_KEYS` and the code
version) and that the DoE still reproduces bit for bit, and submits only the encounters with
``done = 0``. Killing the driver (any signal) loses the tasks in flight; killing a worker loses
nothing, because the scheduler reruns its tasks elsewhere (up to
``distributed.scheduler.allowed-failures`` times, after which the encounter is recorded in
``failures`` and retried by the next run).

Code-version policy: a database is written by one code version. Resuming with another version
(any edit of a ``trace_ocp/*.py`` file changes it) is refused unless ``allow_code_change``;
then each row keeps the version that computed it and ``campaign.code_versions`` lists them all.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import sqlite3
import threading
import time
import traceback
import uuid
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.campaign.identity import (
    SPLIT_RULE,
    STRATEGIES,
    STRATEGY_CHOICES,
    code_version,
    config_dict,
    config_hash,
    design_hash,
    design_table,
    pso_seed,
    split_labels,
    t_col_range_of,
)
from trace_ocp.campaign.schema import (
    KIND,
    SCHEMA_VERSION,
    CampaignError,
    storage_message,
    utc_now,
)
from trace_ocp.campaign.store import CampaignStore
from trace_ocp.config import DEFAULT_CONFIG, DOE_T_COL_MAX_S, TraceConfig
from trace_ocp.encounter import detect
from trace_ocp.maneuvers.waypoints import TIMINGS

SOLVER_CHOICES = ("boundary", "pso", "ipopt")
# The campaign's solver when --solver is not given; everything else follows from this one name.
# The boundary method: the fastest one that matches the dense-grid oracle (docs/comparison.md:
# same verdicts as the oracle, within 0.001 % of its energy, about 10x faster than PSO or IPOPT).
DEFAULT_SOLVER = "boundary"
# Parameters that make a campaign: a database holding other values is refused.
IDENTITY_KEYS = ("kind", "schema_version", "n", "seed", "solver", "strategies", "timing",
                 "t_col_range_s", "config_hash")
# What an identity key means in a database written before the key existed (t_col_range_s:
# identity.t_col_range_of, its config's fixed t_col).
IDENTITY_DEFAULTS = {"timing": "paper"}
# Tasks kept in flight per worker thread: enough to hide the scheduling round trip, few enough
# that a driver kill loses little queued work (queued tasks are simply resubmitted, though).
IN_FLIGHT_PER_THREAD = 2
MIN_IN_FLIGHT = 4
# Log level of the local cluster's processes (module logging). CRITICAL, not ERROR: a worker
# still running while the cluster is torn down after SIGTERM logs "Failed to communicate with
# scheduler during heartbeat" at ERROR, which broke the one-line contract of an interrupted
# run. Nothing is lost: a task's error reaches the driver through its future.
CLUSTER_LOG_LEVEL = logging.CRITICAL
# The local scheduler's HTTP server (health routes; no dashboard): an ephemeral local port.
# Without it the scheduler takes 8787 and, when another cluster holds that port, warns
# "Port 8787 is already in use" on stderr, which broke the one-line contract.
SCHEDULER_HTTP_ADDRESS = "127.0.0.1:0"
# The loggers of the driver process's Dask parts (the local cluster's scheduler runs here).
DASK_LOGGERS = ("distributed", "distributed.scheduler", "distributed.client",
                "distributed.core", "distributed.nanny")


def campaign_params(n: int, seed: int, solver: str, config: TraceConfig,
                    strategies: tuple[str, ...] = STRATEGIES, timing: str = "paper",
                    t_col_range_s: tuple[float, float] | None = None) -> dict[str, Any]:
    """The ``campaign`` table of a new database (identity keys and provenance);
    ``t_col_range_s`` None is the fixed t_col of ``config``."""
    from importlib.metadata import version

    import scipy

    if t_col_range_s is None:
        t_col_range_s = (config.t_col_doe_s, config.t_col_doe_s)
    return {
        "kind": KIND, "schema_version": SCHEMA_VERSION, "n": n, "seed": seed, "solver": solver,
        "strategies": list(strategies), "timing": timing,
        "t_col_range_s": [float(t) for t in t_col_range_s], "config_hash": config_hash(config),
        "config": config_dict(config), "code_version": code_version(),
        "code_versions": [code_version()], "split": SPLIT_RULE,
        "n_test": int(np.sum(split_labels(n, seed, config) == "test")),
        "versions": {"numpy": np.__version__, "scipy": scipy.__version__,
                     "distributed": version("distributed")},
        "created_utc": utc_now(),
    }


def check_strategies(strategies: object) -> tuple[str, ...]:
    """The campaign's strategies in label order (SC, DC, AC, BP), validated. BP (the bump)
    comes with at least one waypoint strategy: a data set's classifier needs two classes."""
    if isinstance(strategies, str) or not isinstance(strategies, (list, tuple)):
        raise ValueError(f"--strategies: must be a list of {STRATEGY_CHOICES}, got {strategies!r}")
    names = [str(s).upper() for s in strategies]
    bad = [s for s in names if s not in STRATEGY_CHOICES]
    if bad or not names or len(set(names)) != len(names):
        raise ValueError(f"--strategies: must be distinct names of {STRATEGY_CHOICES}, "
                         f"got {list(strategies)}")
    if names == ["BP"]:
        raise ValueError("--strategies: BP needs at least one of SC, DC, AC beside it")
    return tuple(s for s in STRATEGY_CHOICES if s in names)


def _check_args(n: object, seed: object, solver: object, workers: object) -> None:
    from trace_ocp.doe import MAX_ENCOUNTERS

    for name, value, lo in (("--n", n, 1), ("--seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
            raise ValueError(f"{name}: must be an integer >= {lo}, got {value!r}")
    if n > MAX_ENCOUNTERS:
        raise ValueError(f"--n: at most {MAX_ENCOUNTERS} encounters (the largest DoE "
                         f"trace_ocp.doe.sample_encounters serves), got {n}")
    if solver not in SOLVER_CHOICES:
        raise ValueError(f"--solver: must be one of {SOLVER_CHOICES}, got {solver!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ValueError(f"--workers: must be a positive integer, got {workers!r}")


def check_identity(meta: dict[str, Any], wanted: dict[str, Any], path: Path,
                   allow_code_change: bool) -> None:
    """Refuse a database made with other parameters (one line naming the first difference)."""
    for key in IDENTITY_KEYS:
        have = (t_col_range_of(meta) if key == "t_col_range_s"
                else meta.get(key, IDENTITY_DEFAULTS.get(key)))
        if have != wanted[key]:
            hint = " (another TraceConfig)" if key == "config_hash" else ""
            raise CampaignError(f"--db: {path} holds a campaign with {key}={have!r}, not "
                                f"{wanted[key]!r}{hint}; use another --db or the same "
                                f"parameters")
    if meta.get("code_version") != code_version() and not allow_code_change:
        versions = meta.get("code_versions", [meta.get("code_version")])
        if code_version() not in versions:
            raise CampaignError(f"--db: {path} was written by code version "
                                f"{versions[-1]}, this is {code_version()}; pass "
                                f"--allow-code-change to resume with mixed versions")


def first_sight_config(scenario: Any, config: TraceConfig) -> TraceConfig:
    """The config that labels an encounter first seen at t1 = 0 (module docstring, "First
    sight"): ``config.for_t_col(t_col)`` of its detected time to collision (eqs. 2–4), on a
    detection horizon that covers the latest first sight a DoE serves
    (:data:`~trace_ocp.config.DOE_T_COL_MAX_S`). The detected t_col is the DoE row's to
    ~1e-12 s (its self-check holds it to 1e-6 s), is the data set's ``t_col_s`` column and is
    what a UAV computes in flight; ``config`` itself when no collision is ahead."""
    p, v = scenario.positions_m, scenario.velocities_mps
    det = detect(p[0], v[0], p[1], v[1], config=config,
                 horizon_s=config.for_t_col(DOE_T_COL_MAX_S).horizon_s)
    return config.for_t_col(det.t_col) if det.collision and det.t_col > 0 else config


def solve_one(task: dict[str, Any]) -> dict[str, Any]:
    """One encounter's work on a worker: its strategies (SC and DC by default) optimized with
    the task's solver (BP, the bump, by the solver :data:`trace_ocp.dataset.BUMP_SOLVERS`
    names), flown in the reference simulator and labelled
    (:func:`trace_ocp.solve.pair.solve_encounter`). With AC among them the planar DoE encounter is
    flown lifted to a level 3-D one (:func:`trace_ocp.scenario.lifted`), every strategy alike.

    ``task``: ``id``, ``p`` and ``v`` ((2, 2) nested lists, A first), ``pso_seed``, ``solver``,
    ``config`` (the campaign's; the encounter is labelled with :func:`first_sight_config`)
    and optionally ``strategies``. Returns the JSON-ready result plus ``id``,
    ``code_version``, ``wall_s`` and ``worker``; an exception becomes ``{"id", "error", ...}``
    so that one bad encounter is recorded instead of ending the campaign.
    """
    from trace_ocp.scenario import Scenario, lifted
    from trace_ocp.solve.pair import solve_encounter

    start = time.perf_counter()
    out: dict[str, Any] = {"id": int(task["id"]), "code_version": code_version(),
                           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        scenario = Scenario(np.asarray(task["p"], dtype=float),
                            np.asarray(task["v"], dtype=float), name=f"encounter-{task['id']}")
        strategies = tuple(task.get("strategies", STRATEGIES))
        if "AC" in strategies:
            scenario = lifted(scenario)
        config = first_sight_config(scenario, task["config"])
        result = solve_encounter(scenario, strategies, (task["solver"],), config,
                                 seed=int(task["pso_seed"]), with_trajectories=False,
                                 timing=task.get("timing", "paper"))
        if result["roles"] != ["A", "B"]:
            raise RuntimeError(f"designation of encounter {task['id']} disagrees with the DoE "
                               f"order: roles {result['roles']}")
        if not result["detection"]["collision"] or result["chosen"] is None:
            raise RuntimeError(f"encounter {task['id']}: no collision detected in a DoE "
                               "scenario")
        out.update(detection=result["detection"], baseline=result["baseline"],
                   maneuvers=result["maneuvers"], chosen=result["chosen"])
    except Exception:
        out["error"] = traceback.format_exc(limit=20)
    out["wall_s"] = time.perf_counter() - start
    return out


def _task(row: Any, solver: str, config: TraceConfig,
          strategies: tuple[str, ...] = STRATEGIES, timing: str = "paper") -> dict[str, Any]:
    return {"id": int(row["id"]), "pso_seed": int(row["pso_seed"]), "solver": solver,
            "config": config, "strategies": list(strategies), "timing": timing,
            "p": [[row["p_a_x_m"], row["p_a_y_m"]], [row["p_b_x_m"], row["p_b_y_m"]]],
            "v": [[row["v_a_x_mps"], row["v_a_y_mps"]], [row["v_b_x_mps"], row["v_b_y_mps"]]]}


def _client(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    """(client, cluster or None): an existing scheduler, or a LocalCluster on this machine."""
    if scheduler is not None:
        from distributed import Client

        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as exc:
            raise CampaignError(f"--scheduler: cannot connect to {scheduler} ({exc})") from None
    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    # The cluster's own logs (tasks cancelled by a shutdown, a busy worker killed after its
    # grace period, a worker's heartbeat to a closed scheduler) would break the one-line
    # contract of an interrupted run; task errors arrive through the futures instead.
    # Ctrl-C in a terminal reaches the whole process group, and only the driver must act on
    # it, shutting the cluster down: the worker processes start with SIGINT blocked, and keep
    # it so (a child inherits the signal mask of the thread that starts it through fork and
    # exec; Dask starts them from threads that distributed's import creates, hence the block
    # before that import). The driver's Ctrl-C during the seconds the cluster takes to start
    # stays pending and is raised once the cluster is up, which is then shut down: one line,
    # no process left. multiprocessing's resource tracker is started first: starting it
    # unblocks SIGINT in the calling thread.
    blocking = threading.current_thread() is threading.main_thread()
    if blocking:
        from multiprocessing import resource_tracker

        resource_tracker.ensure_running()
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    client = cluster = None
    try:
        from distributed import Client, LocalCluster

        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=CLUSTER_LOG_LEVEL,
                               scheduler_kwargs={"dashboard_address": SCHEDULER_HTTP_ADDRESS})
        client = Client(cluster)
    finally:
        if blocking:
            try:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
                time.sleep(0)  # a call: the pending Ctrl-C is raised here, inside the try
            except KeyboardInterrupt:
                _shutdown(client, cluster)
                raise
    return client, cluster


def _shutdown(client: Any, cluster: Any) -> None:
    """Close the client and, for a local cluster, its worker processes (also after an
    interrupt or a failed write). What the cluster logs while it is being closed is about the
    closing itself (after Ctrl-C its scheduler logged "Couldn't gather keys … forgotten" for
    the tasks the shutdown cancelled), so its loggers stay quiet until it is closed."""
    loggers = [logging.getLogger(name) for name in DASK_LOGGERS]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    try:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def run_campaign(n: int, seed: int, db: str | os.PathLike, *, solver: str = DEFAULT_SOLVER,
                 scheduler: str | None = None, workers: int | None = None,
                 config: TraceConfig = DEFAULT_CONFIG, allow_code_change: bool = False,
                 progress: bool = True, max_in_flight: int | None = None,
                 on_result: Callable[[dict], None] | None = None,
                 strategies: Sequence[str] = STRATEGIES, timing: str = "paper",
                 t_col_range_s: Sequence[float] | None = None) -> dict[str, Any]:
    """Run (or resume) the campaign (module docstring); returns the run's summary.

    ``scheduler``: address of an existing Dask scheduler; otherwise a LocalCluster with
    ``workers`` processes (default: the core count), one thread each. ``strategies``: the
    ones labelled (SC and DC; with AC the encounters fly lifted to 3-D). ``timing``: where
    the maneuvers' apex sits (:data:`trace_ocp.maneuvers.waypoints.TIMINGS`; part of the campaign's
    identity, "paper" for a database that predates it). ``t_col_range_s``: (lo, hi) s of the
    DoE's first sight (:func:`trace_ocp.doe.check_t_col_range`; None: the fixed
    ``config.t_col_doe_s``), part of the identity too. Raises ``ValueError``
    (:class:`CampaignError`) for bad arguments and for a database that is not this campaign.
    """
    _check_args(n, seed, solver, workers)
    strategies = check_strategies(strategies)
    if timing not in TIMINGS:
        raise ValueError(f"--timing: must be one of {TIMINGS}, got {timing!r}")
    if not isinstance(config, TraceConfig):
        raise ValueError(f"config: must be a TraceConfig, got {type(config).__name__}")
    from trace_ocp.doe import check_t_col_range

    t_col_range = check_t_col_range(t_col_range_s, config, name="--t-col-range")
    path = Path(db)
    wanted = campaign_params(int(n), int(seed), solver, config, strategies, timing,
                             t_col_range)

    def make_design() -> tuple[np.ndarray, np.ndarray, list[int]]:
        from trace_ocp.doe import sample_encounters

        # None stays None: the fixed DoE of a config the range check would not serve.
        table = design_table(sample_encounters(int(n), int(seed), config,
                                               t_col_range_s=None if t_col_range_s is None
                                               else t_col_range))
        return table, split_labels(int(n), int(seed), config), [pso_seed(seed, i)
                                                                 for i in range(int(n))]

    try:
        return _run(path, n, seed, solver, scheduler, workers, config, allow_code_change,
                    progress, max_in_flight, on_result, wanted, make_design)
    except sqlite3.Error as exc:  # a write that failed (disk full, I/O error) or damage
        raise CampaignError(storage_message(path, exc)) from None


def _run(path: Path, n: int, seed: int, solver: str, scheduler: str | None,
         workers: int | None, config: TraceConfig, allow_code_change: bool, progress: bool,
         max_in_flight: int | None, on_result: Callable[[dict], None] | None,
         wanted: dict[str, Any], make_design: Callable[[], tuple]) -> dict[str, Any]:
    store, created = CampaignStore.open_or_create(path, wanted, make_design)
    started = time.perf_counter()
    try:
        if created:
            store.set_meta("doe_sha256", design_hash(store.design_table()))
        else:
            meta = store.meta()
            check_identity(meta, wanted, path, allow_code_change)
            table, _, _ = make_design()
            if (design_hash(table) != meta.get("doe_sha256")
                    or design_hash(store.design_table()) != meta.get("doe_sha256")):
                raise CampaignError(f"--db: the DoE of n={n}, seed={seed} no longer reproduces "
                                    f"the one stored in {path} (numpy/scipy changed?)")
            versions = meta.get("code_versions", [])
            if code_version() not in versions:
                store.set_meta("code_versions", [*versions, code_version()])
        summary = _drive(store, solver, config, scheduler, workers, progress, max_in_flight,
                         on_result, started)
        store.finish()
        return summary
    finally:
        store.close()


def _record(store: CampaignStore, fut: Any, eid: int) -> dict[str, Any]:
    """Store one finished task's result (or its failure) and return it; a worker running other
    code than the driver stops the campaign."""
    try:
        res = fut.result()
    except Exception as exc:  # KilledWorker, cancelled, unpicklable result …
        res = {"id": eid, "code_version": code_version(),
               "error": f"{type(exc).__name__}: {exc}"}
    fut.release()
    if res["code_version"] != code_version():
        raise CampaignError(f"--scheduler: worker {res.get('worker')} runs trace_ocp "
                            f"{res['code_version']}, the driver {code_version()}; "
                            "install the same code on every worker")
    if "error" in res:
        store.record_failure(eid, res["error"], res["code_version"])
    else:
        store.record_result(res)
    return res


def _drive(store: CampaignStore, solver: str, config: TraceConfig, scheduler: str | None,
           workers: int | None, progress: bool, max_in_flight: int | None,
           on_result: Callable[[dict], None] | None, started: float) -> dict[str, Any]:
    from tqdm import tqdm

    counts = store.counts()
    meta = store.meta()
    strategies = tuple(meta.get("strategies", STRATEGIES))
    timing = meta.get("timing", IDENTITY_DEFAULTS["timing"])
    pending_rows = store.design_rows(store.pending_ids())
    summary: dict[str, Any] = {"db": str(store.path), "n": counts["total"],
                               "already_done": counts["done"], "solved": 0, "failed": 0}
    if not pending_rows:
        summary |= {"done": counts["done"], "wall_s": time.perf_counter() - started,
                    "encounters_per_min": None, "failed_pending": counts["failed_pending"]}
        return summary
    run_id = store.start_run(scheduler, workers if scheduler is None else None)
    solved = failed = 0
    bar = tqdm(total=counts["total"], initial=counts["done"], unit="enc", disable=not progress,
               dynamic_ncols=True, desc="campaign")
    t0 = time.perf_counter()
    client = cluster = None
    try:
        # Inside the try: an interrupt while the cluster starts still shuts it down.
        client, cluster = _client(scheduler, workers)
        # After the cluster: importing distributed starts the threads its workers inherit
        # their signal mask from (_client).
        from distributed import as_completed
        threads = sum(client.nthreads().values())
        window = max_in_flight or max(MIN_IN_FLIGHT, IN_FLIGHT_PER_THREAD * max(threads, 1))
        queue = deque(pending_rows)
        token = uuid.uuid4().hex[:8]
        ids: dict[Any, int] = {}
        results = as_completed()

        def submit_next() -> None:
            row = queue.popleft()
            task = _task(row, solver, config, strategies, timing)
            fut = client.submit(solve_one, task, pure=False,
                                key=f"trace-encounter-{row['id']}-{token}")
            ids[fut] = int(row["id"])
            results.add(fut)

        for _ in range(min(window, len(queue))):
            submit_next()
        for fut in results:
            res = _record(store, fut, ids.pop(fut))
            if "error" in res:
                failed += 1
                bar.set_postfix(failed=failed)
            else:
                solved += 1
                bar.update(1)
            store.update_run(run_id, solved, failed, time.perf_counter() - t0)
            store.checkpoint()
            if on_result is not None and "error" not in res:
                on_result(res)
            if queue:
                submit_next()
    finally:
        bar.close()
        elapsed = time.perf_counter() - t0
        try:
            store.end_run(run_id, solved, failed, elapsed)
        except sqlite3.Error:
            pass  # the disk that failed a result fails this too; the run row stays open
        finally:
            _shutdown(client, cluster)
    counts = store.counts()
    summary |= {"solved": solved, "failed": failed, "done": counts["done"],
                "failed_pending": counts["failed_pending"], "wall_s": elapsed,
                "encounters_per_min": 60.0 * solved / elapsed if elapsed > 0 else None}
    return summary
