"""Fixtures shared by the benchmarks."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def models():
    """The default decision models (trace_ocp.learn.persist.DEFAULT_MODEL_DIR)."""
    from trace_ocp.learn import DecisionModels

    return DecisionModels.load()
