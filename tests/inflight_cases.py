"""Encounters shared by the in-flight tests (tests/test_inflight.py, tests/test_onboard_loop.py)."""

from __future__ import annotations

import numpy as np


def meeting(speeds_headings: list[tuple[float, float]], t_col_s: float, miss_m: float = 0.5
            ) -> tuple[np.ndarray, np.ndarray]:
    """Two UAVs meeting (miss_m apart across UAV 1's heading) at t_col_s: (2, 2) states."""
    v = np.array([[s * np.cos(np.radians(h)), s * np.sin(np.radians(h))]
                  for s, h in speeds_headings])
    at = np.array([[0.0, 0.0], [-miss_m * v[0, 1], miss_m * v[0, 0]] / np.linalg.norm(v[0])])
    return at - v * t_col_s, v
