"""The solver disk cache (trace_ocp.optimize.ocp.cache): location, key, atomic and checked entries,
and
solvers restored from it that solve exactly as freshly built ones."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import trace_ocp
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.encounter import designate, detect
from trace_ocp.maneuvers.waypoints import Strategy, attribute_bounds, t2_bounds
from trace_ocp.optimize.ocp import cache, collocation, shooting, solve_maneuver
from trace_ocp.optimize.ocp.collocation import CollocationSettings
from trace_ocp.optimize.ocp.shooting import ShootingSettings
from trace_ocp.scenario import BUILTIN

PACKAGE = Path(trace_ocp.__file__).resolve().parent
# A coarse grid: a quicker build, the same code paths as the default.
SMALL = CollocationSettings(intervals_per_phase=(1, 2, 2, 1), degree=2, checks_per_interval=2)
# The same with few iterations: on the head-on SC problem the feasibility phase and the energy
# NLP both stop at the limit, with the same iterates whether built or restored.
SMALL_CAPPED = CollocationSettings(intervals_per_phase=(1, 2, 2, 1), degree=2,
                                   checks_per_interval=2, ipopt=(("max_iter", 20),))


@pytest.fixture
def cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A private cache directory, and empty in-process caches (so the disk is consulted)."""
    root = tmp_path / "cache"
    monkeypatch.setenv(cache.CACHE_ENV, str(root))
    monkeypatch.setattr(collocation, "_CACHE", {})
    monkeypatch.setattr(shooting, "_CACHE", {})
    return root


def _encounter(name: str) -> tuple[np.ndarray, np.ndarray, float]:
    sc = BUILTIN[name]
    p, v = sc.positions_m, sc.velocities_mps
    if designate(p[0], v[0], p[1], v[1]).swapped:
        p, v = p[::-1].copy(), v[::-1].copy()
    return p, v, float(detect(p[0], v[0], p[1], v[1]).t_col)


def _entries(root: Path) -> list[Path]:
    return sorted((root / "solvers").iterdir()) if (root / "solvers").is_dir() else []


def _tiny(scale: float = 2.0) -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function("tiny", [x], [scale * ca.sumsqr(x)])


class _Tiny:
    """A stand-in for a solver: one Function and one number of layout."""

    def __init__(self, fn: ca.Function, n: int) -> None:
        self.fn, self.n = fn, n


def _cached_tiny(key: dict, builds: list[int], scale: float = 2.0) -> tuple[_Tiny, bool]:
    def build() -> _Tiny:
        builds.append(1)
        return _Tiny(_tiny(scale), 3)

    obj, _, restored = cache.cached(key, build, lambda t: ({"n": t.n}, {"fn": t.fn}),
                                    lambda data, fns: _Tiny(fns["fn"], int(data["n"])))
    return obj, restored


# -- where, and what the key holds ---------------------------------------------------------------

def test_cache_root_follows_env_then_xdg_then_home(monkeypatch: pytest.MonkeyPatch,
                                                   tmp_path: Path) -> None:
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "mine"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_root() == tmp_path / "mine"
    monkeypatch.setenv(cache.CACHE_ENV, "off")
    assert cache.cache_root() is None
    monkeypatch.delenv(cache.CACHE_ENV)
    assert cache.cache_root() == tmp_path / "xdg" / "trace-ocp"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.cache_root() == tmp_path / "home" / ".cache" / "trace-ocp"


def test_config_digest_is_the_campaign_config_hash() -> None:
    from trace_ocp.campaign.store import config_hash

    assert DEFAULT_CONFIG.digest() == config_hash(DEFAULT_CONFIG)
    gains = DEFAULT_CONFIG.gains.__class__(kp_pos_per_s2=9.0)
    assert DEFAULT_CONFIG.replace(gains=gains).digest() != DEFAULT_CONFIG.digest()
    assert DEFAULT_CONFIG.replace(v_max_mps=14.0).digest() != DEFAULT_CONFIG.digest()


def test_key_separates_everything_the_build_depends_on() -> None:
    base = cache.transcription_key("collocation", Strategy.SC, 2, DEFAULT_CONFIG, SMALL)
    variants = [
        cache.transcription_key("collocation", Strategy.DC, 2, DEFAULT_CONFIG, SMALL),
        cache.transcription_key("collocation", Strategy.SC, 3, DEFAULT_CONFIG, SMALL),
        cache.transcription_key("collocation", Strategy.SC, 2,
                                DEFAULT_CONFIG.replace(d_safe_m=3.5), SMALL),
        cache.transcription_key("collocation", Strategy.SC, 2, DEFAULT_CONFIG,
                                CollocationSettings(ipopt=(("max_iter", 3),))),
        cache.transcription_key("shooting", Strategy.SC, 2, DEFAULT_CONFIG, ShootingSettings(),
                                steps=[1, 2, 3, 4]),
        cache.transcription_key("shooting", Strategy.SC, 2, DEFAULT_CONFIG, ShootingSettings(),
                                steps=[1, 2, 3, 5]),
    ]
    names = {cache.entry_name(k) for k in [base, *variants]}
    assert len(names) == 1 + len(variants)
    assert base["code_version"] == cache.code_version()
    assert base["casadi_version"] == ca.__version__
    assert cache.code_version().startswith(trace_ocp.__version__ + "+nlp.")


def _imported_modules(path: Path) -> set[Path]:
    """Package files imported at module level by ``path``."""
    found = set()
    for node in ast.parse(path.read_text()).body:
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            if not name.startswith("trace_ocp."):
                continue
            rel = Path(*name.split(".")[1:])
            for candidate in (PACKAGE / rel.with_suffix(".py"), PACKAGE / rel / "__init__.py"):
                if candidate.is_file():
                    found.add(candidate)
                    break
    return found


def test_nlp_sources_cover_what_the_nlp_modules_import() -> None:
    listed = {PACKAGE / rel for rel in cache.NLP_SOURCES}
    assert all(p.is_file() for p in listed)
    # optimize/ocp/__init__ (the driver) and the docstring-only role packages are imported for
    # the package, not for the NLP's definition.
    imported = set().union(*(_imported_modules(p) for p in listed)) - {
        PACKAGE / "optimize/ocp/__init__.py", PACKAGE / "maneuvers/__init__.py",
        PACKAGE / "sim/__init__.py", PACKAGE / "optimize/__init__.py"}
    assert imported <= listed, sorted(str(p.relative_to(PACKAGE)) for p in imported - listed)


# -- entries: atomic, checked, rebuilt when bad --------------------------------------------------

def test_miss_builds_and_stores_then_hit_restores(cache_dir: Path) -> None:
    key = cache.solver_key("tiny", n=1)
    builds: list[int] = []
    first, restored = _cached_tiny(key, builds)
    assert not restored and builds == [1]
    second, restored = _cached_tiny(key, builds)
    assert restored and builds == [1]
    assert float(second.fn([1.0, 2.0, 3.0])) == float(first.fn([1.0, 2.0, 3.0])) == 28.0
    (entry,) = _entries(cache_dir)
    meta = json.loads((entry / cache.META_FILE).read_text())
    assert meta["key"] == key and set(meta["files"]) == {"fn"}


@pytest.mark.parametrize("damage", ["truncate", "flip", "meta", "no_meta", "foreign_key",
                                    "missing_file"])
def test_damaged_entry_is_rebuilt_never_used(cache_dir: Path, damage: str) -> None:
    key = cache.solver_key("tiny", n=2)
    builds: list[int] = []
    _cached_tiny(key, builds)
    (entry,) = _entries(cache_dir)
    data = entry / "fn.casadi"
    if damage == "truncate":
        data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    elif damage == "flip":  # same size, other content: only the checksum sees it
        raw = bytearray(data.read_bytes())
        raw[len(raw) // 2] ^= 0x01
        data.write_bytes(bytes(raw))
    elif damage == "meta":
        (entry / cache.META_FILE).write_text("{not json")
    elif damage == "no_meta":
        (entry / cache.META_FILE).unlink()
    elif damage == "foreign_key":
        meta = json.loads((entry / cache.META_FILE).read_text())
        meta["key"]["n"] = 99
        (entry / cache.META_FILE).write_text(json.dumps(meta))
    else:
        data.unlink()
    obj, restored = _cached_tiny(key, builds, scale=3.0)
    assert not restored and builds == [1, 1]
    assert float(obj.fn([1.0, 0.0, 0.0])) == 3.0  # the rebuilt object, not the damaged one
    (entry,) = _entries(cache_dir)  # and its fresh entry replaced the damaged one
    obj, restored = _cached_tiny(key, builds)
    assert restored and float(obj.fn([1.0, 0.0, 0.0])) == 3.0


def test_stale_code_version_misses(cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    builds: list[int] = []
    _cached_tiny(cache.solver_key("tiny", n=3), builds)
    monkeypatch.setattr(cache, "code_version", lambda: "0.0.0+nlp.000000000000")
    _, restored = _cached_tiny(cache.solver_key("tiny", n=3), builds)
    assert not restored and builds == [1, 1]
    assert len(_entries(cache_dir)) == 2


def test_deferred_file_is_checked_when_read(cache_dir: Path) -> None:
    key = cache.solver_key("tiny", n=4)
    cache.store_entry(cache_dir / "solvers" / cache.entry_name(key), key, {}, {"fn": _tiny()})
    (entry,) = _entries(cache_dir)
    _, functions = cache.load_entry(entry, key, deferred=("fn",))
    assert callable(functions["fn"]) and not isinstance(functions["fn"], ca.Function)
    (entry / "fn.casadi").write_bytes(b"garbage")
    with pytest.raises(cache.CacheEntryError):
        functions["fn"]()
    assert _entries(cache_dir) == []


def test_least_recently_used_entries_are_evicted_beyond_the_cap(
        cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    builds: list[int] = []
    keys = [cache.solver_key("tiny", n=10 + i) for i in range(3)]
    for key in keys:
        _cached_tiny(key, builds)
    names = {cache.entry_name(k) for k in keys}
    assert {p.name for p in _entries(cache_dir)} == names
    entry_mb = max(sum(f.stat().st_size for f in p.iterdir()) for p in _entries(cache_dir)) / 1e6
    # Oldest use first: key 0 was used last (a load touches its meta), so key 1 is the oldest.
    for age_s, key in ((300, keys[1]), (200, keys[2]), (100, keys[0])):
        meta = cache_dir / "solvers" / cache.entry_name(key) / cache.META_FILE
        past = meta.stat().st_mtime - age_s
        os.utime(meta, (past, past))
    _, restored = _cached_tiny(keys[0], builds)  # a hit: the newest use now
    assert restored
    # A dead writer's temporary directory, two hours old, goes too; a fresh one stays.
    stale = cache_dir / "solvers" / ".tmp-dead"
    fresh = cache_dir / "solvers" / ".tmp-live"
    stale.mkdir()
    fresh.mkdir()
    old = stale.stat().st_mtime - 2 * cache.STALE_TMP_S
    os.utime(stale, (old, old))
    # Room for about two entries: the next store keeps itself and evicts the oldest uses.
    monkeypatch.setenv(cache.CACHE_MAX_ENV, str(2.5 * entry_mb))
    new_key = cache.solver_key("tiny", n=20)
    _cached_tiny(new_key, builds)
    left = {p.name for p in _entries(cache_dir)}
    assert left == {cache.entry_name(new_key), cache.entry_name(keys[0]), fresh.name}


@pytest.mark.parametrize("value", ["0", "-5", "lots", "inf", "nan"])
def test_bad_cache_size_cap_is_refused_by_name(monkeypatch: pytest.MonkeyPatch,
                                               value: str) -> None:
    monkeypatch.setenv(cache.CACHE_MAX_ENV, value)
    with pytest.raises(ValueError, match=cache.CACHE_MAX_ENV):
        cache.max_bytes()


def test_second_writer_keeps_the_first_entry(cache_dir: Path) -> None:
    key = cache.solver_key("tiny", n=5)
    directory = cache_dir / "solvers" / cache.entry_name(key)
    assert cache.store_entry(directory, key, {"n": 1}, {"fn": _tiny(2.0)})
    assert cache.store_entry(directory, key, {"n": 2}, {"fn": _tiny(5.0)})
    data, functions = cache.load_entry(directory, key)
    assert data == {"n": 1} and float(functions["fn"]([1.0, 0.0, 0.0])) == 2.0
    assert [p.name for p in _entries(cache_dir)] == [directory.name]  # no temporary left


def test_unwritable_cache_falls_back_to_memory(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    monkeypatch.setenv(cache.CACHE_ENV, str(blocker))
    builds: list[int] = []
    obj, restored = _cached_tiny(cache.solver_key("tiny", n=6), builds)
    assert not restored and builds == [1] and float(obj.fn([1.0, 0.0, 0.0])) == 2.0


CONCURRENT_WRITER = textwrap.dedent("""
    import sys, time
    import casadi as ca
    from trace_ocp.optimize.ocp import cache

    def build():
        time.sleep(0.5)  # both processes are building when the first one stores
        x = ca.SX.sym("x", 3)
        return ca.Function("tiny", [x], [2.0 * ca.sumsqr(x)])

    fn, _, restored = cache.cached(cache.solver_key("tiny", n=7), build,
                                   lambda f: ({}, {"fn": f}), lambda _, fns: fns["fn"])
    print(float(fn([1.0, 2.0, 3.0])), restored)
""")


def test_two_processes_building_the_same_key(cache_dir: Path) -> None:
    env = {**__import__("os").environ, cache.CACHE_ENV: str(cache_dir),
           "PYTHONPATH": str(PACKAGE.parent)}
    procs = [subprocess.Popen([sys.executable, "-c", CONCURRENT_WRITER], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [err for _, err in outs]
    assert all(out.split()[0] == "28.0" for out, _ in outs)
    (entry,) = _entries(cache_dir)
    key = cache.solver_key("tiny", n=7)
    assert entry.name == cache.entry_name(key)
    _, functions = cache.load_entry(entry, key)
    assert float(functions["fn"]([1.0, 2.0, 3.0])) == 28.0


# -- restored solvers solve as fresh ones --------------------------------------------------------

def _same_solution(a: object, b: object) -> None:
    assert [r.kind for r in a.starts] == [r.kind for r in b.starts]
    assert [r.iterations for r in a.starts] == [r.iterations for r in b.starts]
    for ra, rb in zip(a.starts, b.starts, strict=True):
        assert rb.objective_J == pytest.approx(ra.objective_J, rel=1e-12, abs=1e-9)
    assert (b.status, b.phase) == (a.status, a.phase)
    assert b.model_energy_J == pytest.approx(a.model_energy_J, rel=1e-12, abs=1e-9)
    assert b.flown_energy_J == pytest.approx(a.flown_energy_J, rel=1e-12, abs=1e-9)
    assert b.t2_s == pytest.approx(a.t2_s, abs=1e-9)
    assert b.attribute == pytest.approx(a.attribute, abs=1e-9)


def _built_then_restored(cache_dir: Path, monkeypatch: pytest.MonkeyPatch, demo: str,
                         strategy: str, **kw: object) -> tuple[object, object]:
    """Solutions of one problem: by solvers built in this process (and stored), then by
    solvers restored from the disk cache (the in-process caches emptied in between)."""
    p, v, t_col = _encounter(demo)
    built = solve_maneuver(p, v, t_col, strategy, **kw)
    assert _entries(cache_dir)
    monkeypatch.setattr(collocation, "_CACHE", {})
    monkeypatch.setattr(shooting, "_CACHE", {})
    return built, solve_maneuver(p, v, t_col, strategy, **kw)


def test_restored_collocation_solves_as_fresh(cache_dir: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """The head-on demo, DC: a feasible seed, the energy NLP and its refinement."""
    built_solvers = collocation._CACHE
    built, restored = _built_then_restored(cache_dir, monkeypatch, "head-on", "dc",
                                           settings=SMALL)
    assert built.success and built.iterations > 5
    _same_solution(built, restored)
    # The restored solver read its energy NLP at the first solve, its feasibility-phase rows
    # never (that NLP was not needed); its layout is the built one's.
    solver = collocation._CACHE[(Strategy.DC, 2, DEFAULT_CONFIG, SMALL)]
    assert solver._solver is not None and solver._separation._parts is None
    assert solver.prepare_solve() == 0.0
    assert solver is not built_solvers[(Strategy.DC, 2, DEFAULT_CONFIG, SMALL)]
    built_solver = built_solvers[(Strategy.DC, 2, DEFAULT_CONFIG, SMALL)]
    assert solver.layout.w_slices == built_solver.layout.w_slices
    assert solver.path_times == built_solver.path_times
    np.testing.assert_array_equal(solver._lbx, built_solver._lbx)
    assert len(_entries(cache_dir)) == 1  # the feasibility phase was not needed
    # The restored solve reports its load as the one-off cost, not as solve time.
    assert 0.0 < restored.build_s


def test_restored_feasibility_phase_solves_as_fresh(cache_dir: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """The head-on demo, SC: no seed flies feasible, so the feasibility phase (MaxSeparation)
    runs first; its NLP is built, stored, then restored like the energy NLP."""
    built, restored = _built_then_restored(cache_dir, monkeypatch, "head-on", "sc",
                                           settings=SMALL_CAPPED)
    assert built.starts[0].kind == "separation" and built.starts[0].iterations > 5
    _same_solution(built, restored)
    kinds = sorted(p.name.rsplit("-", 1)[0] for p in _entries(cache_dir))
    assert kinds == ["collocation", "collocation-separation"]


def test_preload_reads_the_energy_nlps_in_a_thread(cache_dir: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """solve_encounter's preload: the later strategies' energy NLPs are read from the disk
    cache in a background thread; a solve that asks for one meanwhile waits for that read (one
    load, not two) and then solves as a freshly built solver does."""
    p, v, t_col = _encounter("head-on")
    built = solve_maneuver(p, v, t_col, "DC", settings=SMALL)
    collocation.get_solver(Strategy.SC, 2, DEFAULT_CONFIG, SMALL)
    monkeypatch.setattr(collocation, "_CACHE", {})
    loads: list[str] = []
    real_load = cache._load_file

    def counted(directory: Path, name: str, info: dict) -> ca.Function:
        loads.append(name)
        return real_load(directory, name, info)

    monkeypatch.setattr(cache, "_load_file", counted)
    thread = collocation.preload([Strategy.SC, Strategy.DC], 2, DEFAULT_CONFIG, SMALL)
    restored = solve_maneuver(p, v, t_col, "DC", settings=SMALL)  # races the thread
    thread.join(timeout=60)
    assert not thread.is_alive()
    _same_solution(built, restored)
    # Each solver's diagnostics and energy NLP read once, whoever got there first.
    assert sorted(loads) == ["diagnostics", "diagnostics", "solver", "solver"]
    for strategy in (Strategy.SC, Strategy.DC):
        solver = collocation._CACHE[(strategy, 2, DEFAULT_CONFIG, SMALL)]
        assert solver._solver is not None and solver.prepare_solve() == 0.0


def test_restored_solver_with_damaged_files_builds_them(cache_dir: Path) -> None:
    """The deferred files (energy NLP, feasibility-phase rows) go bad after the restore: the
    solver builds what it needs and gives the fresh build's iterates."""
    p, v, t_col = _encounter("head-on")
    fresh, _ = collocation.get_solver(Strategy.SC, 2, DEFAULT_CONFIG, SMALL_CAPPED)
    collocation._CACHE.clear()
    restored, _ = collocation.get_solver(Strategy.SC, 2, DEFAULT_CONFIG, SMALL_CAPPED)
    (entry,) = _entries(cache_dir)
    for name in ("solver", "separation_parts"):
        (entry / f"{name}.casadi").write_bytes(b"garbage")
    params = fresh.parameters(p, v, t_col)
    t2_lim = t2_bounds(t_col, DEFAULT_CONFIG)
    a_lim = attribute_bounds(Strategy.SC, v, DEFAULT_CONFIG)
    w0 = fresh.initial_guess(p, v, t_col, t2_lim[0], 0.5 * a_lim[1], params)
    a = fresh.solve(params, w0, t2_lim, a_lim, 3.05, 15.0)
    b = restored.solve(params, w0, t2_lim, a_lim, 3.05, 15.0)
    assert b.iterations == a.iterations > 5
    assert b.objective_J == pytest.approx(a.objective_J, abs=1e-9)
    assert _entries(cache_dir) == []  # the damaged entry is gone
    # The restored solver first: it builds the feasibility phase's NLP (from rows it has to
    # build anew) and stores it; the fresh one then loads that.
    (b, _), (a, _) = (s.solve_separation(params, w0, t2_lim, a_lim, 3.05, 15.0)
                      for s in (restored, fresh))
    assert restored._separation._parts is not None
    assert b.iterations == a.iterations > 5
    np.testing.assert_allclose(b.w, a.w, rtol=0, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("demo", ["head-on", "crossing"])
@pytest.mark.parametrize("strategy", ["sc", "dc"])
@pytest.mark.parametrize("transcription", ["collocation", "shooting"])
def test_restored_solvers_solve_as_fresh_demos(cache_dir: Path,
                                               monkeypatch: pytest.MonkeyPatch, demo: str,
                                               strategy: str, transcription: str) -> None:
    built, restored = _built_then_restored(cache_dir, monkeypatch, demo, strategy,
                                           transcription=transcription)
    _same_solution(built, restored)


def test_restored_shooting_solves_as_fresh(cache_dir: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """Its compiled RK4 code travels inside the entry: the restored solver compiles nothing."""
    settings = ShootingSettings(max_step_s=0.1)
    built, restored = _built_then_restored(cache_dir, monkeypatch, "crossing", "dc",
                                           transcription="shooting", settings=settings)
    _same_solution(built, restored)
    assert restored.build_s < 0.5 * built.build_s


def test_numba_functions_cache_their_compile_across_processes() -> None:
    """The simulator's compiled functions (and minimum snap's) keep numba's machine code on
    disk, so a second process does not compile them again."""
    import numba
    from numba.core.caching import NullCache

    from trace_ocp.minsnap import numeric as minsnap
    from trace_ocp.sim.quadrotor import controller, dynamics, simulator

    dispatchers = [obj for module in (dynamics, controller, simulator, minsnap)
                   for obj in vars(module).values()
                   if isinstance(obj, numba.core.registry.CPUDispatcher)]
    assert len(dispatchers) >= 10
    uncached = [d.py_func.__name__ for d in dispatchers if isinstance(d._cache, NullCache)]
    assert uncached == []


JIT_PROCESS = textwrap.dedent("""
    from trace_ocp.maneuvers.waypoints import Strategy
    from trace_ocp.optimize.ocp import shooting
    from trace_ocp.optimize.ocp.shooting import ShootingSettings

    _, seconds = shooting.get_solver(Strategy.DC, 2, 4.8, settings=ShootingSettings(max_step_s=0.1))
    print(seconds)
""")


@pytest.mark.slow
def test_shooting_entry_leaves_no_jit_directory(cache_dir: Path, tmp_path: Path) -> None:
    """A process that builds a shooting entry and one that loads it both leave their temporary
    directory clean (CasADi writes a loaded entry's shared objects back to the builder's JIT
    directory, which the loader then removes)."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**__import__("os").environ, cache.CACHE_ENV: str(cache_dir), "TMPDIR": str(tmp),
           "PYTHONPATH": str(PACKAGE.parent)}
    seconds = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", JIT_PROCESS], env=env, capture_output=True,
                             text=True, timeout=600, check=True).stdout
        seconds.append(float(out.split()[-1]))
        assert sorted(p.name for p in tmp.iterdir() if p.name.startswith("trace_ocp_jit")) == []
    assert seconds[1] < 0.5 * seconds[0]  # the second process loaded, compiled nothing
