"""The transcription interface (trace_ocp.optimize.ocp.transcription): both methods implement it."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.maneuvers.waypoints import reciprocal_problem
from trace_ocp.optimize.ocp import driver
from trace_ocp.optimize.ocp.collocation import CollocationSettings, CollocationSolver
from trace_ocp.optimize.ocp.shooting import ShootingSettings, ShootingSolver
from trace_ocp.optimize.ocp.transcription import METHODS, Transcription, transcribe
from trace_ocp.solve.pair import TRANSCRIPTIONS

MEMBERS = [name for name, value in vars(Transcription).items()
           if callable(value) and not name.startswith("_")]


def test_the_interface_lists_what_the_driver_calls():
    assert set(MEMBERS) == {"initial_separation_margin_m", "parameters", "initial_guess",
                            "prepare_solve", "solve", "solve_separation", "attributes",
                            "evaluate"}
    # The driver reaches its solver only through these names (and the data attributes).
    source = inspect.getsource(driver)
    used = {name for name in dir(CollocationSolver) if f"solver.{name}(" in source}
    assert used <= set(MEMBERS)


@pytest.mark.parametrize("cls", [CollocationSolver, ShootingSolver])
@pytest.mark.parametrize("name", MEMBERS)
def test_both_methods_implement_every_member_with_its_signature(cls, name):
    want = list(inspect.signature(getattr(Transcription, name)).parameters.values())
    have = list(inspect.signature(getattr(cls, name)).parameters.values())
    assert [p.name for p in have[:len(want)]] == [p.name for p in want], (cls.__name__, name)
    for p_have, p_want in zip(have, want, strict=False):
        assert p_have.default == p_want.default, (cls.__name__, name, p_have.name)
    # A method may take more than the interface asks, but only as optional extras
    # (collocation's initial_guess can reuse a flight already flown).
    assert all(p.default is not inspect.Parameter.empty for p in have[len(want):])


def test_registry_matches_the_cli_and_refuses_by_name():
    assert tuple(METHODS) == TRANSCRIPTIONS == driver.TRANSCRIPTIONS
    assert METHODS["collocation"].settings_type is CollocationSettings
    assert METHODS["shooting"].settings_type is ShootingSettings
    problem = reciprocal_problem(np.array([[-20.0, 0.0], [20.0, 0.5]]),
                                 np.array([[4.0, 0.0], [-4.0, 0.0]]), 4.6, "DC")
    with pytest.raises(ValueError, match="transcription: must be one of"):
        transcribe("pseudospectral", problem, DEFAULT_CONFIG)
    with pytest.raises(ValueError, match="settings: shooting takes ShootingSettings"):
        transcribe("shooting", problem, DEFAULT_CONFIG, CollocationSettings())


@pytest.mark.slow
@pytest.mark.parametrize("name", list(METHODS))
def test_transcribed_solvers_are_transcriptions(name):
    problem = reciprocal_problem(np.array([[-20.0, 0.0], [20.0, 0.5]]),
                                 np.array([[4.0, 0.0], [-4.0, 0.0]]), 4.6, "DC")
    solver, _ = transcribe(name, problem, DEFAULT_CONFIG)
    assert isinstance(solver, Transcription)
    assert solver.strategy is problem.strategy and solver.n_sep > 0
