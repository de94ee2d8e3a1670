"""Encounter scenarios: the JSON file format of the CLI and the built-in encounters.

A scenario file is ``{"uavs": [{"position": [x, y], "velocity": [vx, vy]}, {...}]}``; positions in
m and velocities in m/s at the decision time t1 = 0, 2-vectors or 3-vectors (all UAVs alike).
Files are UTF-8 (a byte-order mark is accepted), at most :data:`MAX_FILE_BYTES` and at most
:data:`trace_ocp.config.MAX_SCENARIO_UAVS` UAVs (the most any command serves); a key that is not
part of the format (``"velocity_units"``, say) is refused rather than silently ignored.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, MAX_SCENARIO_UAVS, TraceConfig
from trace_ocp.envelope import check_states

# A scenario of a few UAVs is a few hundred bytes; a larger file is not a scenario.
MAX_FILE_BYTES = 1 << 20
# A list of scenarios (evaluate --scenarios): up to 10 000 encounters, ~200 B each with two UAVs.
MAX_SCENARIOS = 10_000
MAX_LIST_FILE_BYTES = 8 << 20
UAV_KEYS = frozenset({"position", "velocity"})
SCENARIO_KEYS = frozenset({"uavs"})


@dataclass(frozen=True)
class Scenario:
    """UAV states at t1 in the order given by the user; shapes (U, dim), dim 2 or 3."""

    positions_m: np.ndarray
    velocities_mps: np.ndarray
    name: str = "scenario"

    def __post_init__(self) -> None:
        p = np.asarray(self.positions_m, dtype=float)
        v = np.asarray(self.velocities_mps, dtype=float)
        if p.ndim != 2 or p.shape[1] not in (2, 3):
            raise ValueError(f"uavs[*].position: expected 2- or 3-vectors, got shape {p.shape}")
        if v.shape != p.shape:
            raise ValueError(f"uavs[*].velocity: shape {v.shape} does not match positions")
        if p.shape[0] < 2:
            raise ValueError(f"uavs: an encounter needs at least 2 UAVs, got {p.shape[0]}")
        for name, arr in (("position", p), ("velocity", v)):
            bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
            if bad.size:
                raise ValueError(f"uavs[{bad[0]}].{name}: must be finite numbers")
        object.__setattr__(self, "positions_m", p)
        object.__setattr__(self, "velocities_mps", v)

    @property
    def n_uavs(self) -> int:
        return self.positions_m.shape[0]

    @property
    def dim(self) -> int:
        return self.positions_m.shape[1]

    def to_dict(self) -> dict:
        return {"uavs": [{"position": p.tolist(), "velocity": v.tolist()}
                         for p, v in zip(self.positions_m, self.velocities_mps, strict=True)]}


def _vector(entry: dict, key: str, index: int) -> list[float]:
    if key not in entry:
        raise ValueError(f"uavs[{index}].{key}: missing")
    value = entry[key]
    if (not isinstance(value, list) or len(value) not in (2, 3)
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)):
        raise ValueError(f"uavs[{index}].{key}: must be a list of 2 or 3 numbers, got {value!r}")
    try:
        return [float(x) for x in value]
    except OverflowError:  # an integer literal beyond the float range
        raise ValueError(f"uavs[{index}].{key}: numbers must lie within the float range "
                         f"(about ±1.8e308)") from None


def scenario_from_dict(data: object, name: str = "scenario") -> Scenario:
    """Parse the scenario JSON object; every problem raises ``ValueError`` naming the field."""
    if not isinstance(data, dict) or "uavs" not in data:
        raise ValueError('uavs: the scenario must be an object with a "uavs" list')
    uavs = data["uavs"]
    unknown = sorted(set(data) - SCENARIO_KEYS)
    if unknown:
        raise ValueError(f"{unknown[0]}: is not a scenario key (the file holds only \"uavs\")")
    if not isinstance(uavs, list) or len(uavs) < 2:
        raise ValueError("uavs: must be a list of at least 2 UAVs")
    if len(uavs) > MAX_SCENARIO_UAVS:  # refused before any UAV is read
        raise ValueError(f"uavs: {len(uavs)} UAVs; no command serves more than "
                         f"{MAX_SCENARIO_UAVS} (solve --solver pso; README \"Limits\")")
    positions, velocities = [], []
    for i, entry in enumerate(uavs):
        if not isinstance(entry, dict):
            raise ValueError(f"uavs[{i}]: must be an object with position and velocity")
        extra = sorted(set(entry) - UAV_KEYS)
        if extra:
            raise ValueError(f"uavs[{i}].{extra[0]}: is not a UAV key (position in m, "
                             "velocity in m/s)")
        positions.append(_vector(entry, "position", i))
        velocities.append(_vector(entry, "velocity", i))
    dims = {len(p) for p in positions} | {len(v) for v in velocities}
    if len(dims) != 1:
        raise ValueError("uavs: all positions and velocities must have the same dimension")
    return Scenario(np.array(positions), np.array(velocities), name=name)


def check_scenario(scenario: Scenario, config: TraceConfig = DEFAULT_CONFIG) -> Scenario:
    """The physical envelope (:mod:`trace_ocp.envelope`) on every UAV of ``scenario``:
    coordinates within ±``position_max_m``, speeds in (0, V_max], no two UAVs at one point;
    refusals name ``uavs[i].position`` / ``uavs[i].velocity``. Returns the scenario."""
    check_states(scenario.positions_m, scenario.velocities_mps, config,
                 names=("uavs[{i}].position", "uavs[{i}].velocity"))
    return scenario


def _read_json(path: Path, flag: str, max_bytes: int) -> object:
    """The JSON value of a small file; every problem raises ``ValueError`` naming ``flag`` and
    the file."""
    try:
        with path.open("rb") as fh:
            raw = fh.read(max_bytes + 1)
    except OSError as exc:
        raise ValueError(f"{flag}: cannot read {path}: {exc.strerror}") from None
    if len(raw) > max_bytes:
        raise ValueError(f"{flag}: {path} is larger than {max_bytes // 1024} KiB; "
                         "a scenario is a few UAV states")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{flag}: {path} is not UTF-8 text (byte {exc.start})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{flag}: {path} is not valid JSON ({exc.msg}, line {exc.lineno})"
                         ) from None
    except RecursionError:
        raise ValueError(f"{flag}: {path} is nested too deeply to be a scenario") from None
    except ValueError as exc:  # an integer literal beyond Python's 4300-digit conversion limit
        raise ValueError(f"{flag}: {path} is not a scenario ({exc})") from None


def load_scenario(path: str | Path, config: TraceConfig = DEFAULT_CONFIG) -> Scenario:
    """Read a scenario file and check it against the physical envelope of ``config``;
    unreadable, oversized, non-UTF-8, too deeply nested, malformed or out-of-envelope files
    raise ``ValueError`` naming the file and the field."""
    path = Path(path)
    data = _read_json(path, "--scenario", MAX_FILE_BYTES)
    try:
        return check_scenario(scenario_from_dict(data, name=path.stem), config)
    except ValueError as exc:
        raise ValueError(f"--scenario {path}: {exc}") from None


def load_scenarios(path: str | Path, config: TraceConfig = DEFAULT_CONFIG,
                   flag: str = "--scenarios") -> list[Scenario]:
    """A JSON list of scenarios in the format of :func:`load_scenario` (a single scenario
    object too), each checked; at most :data:`MAX_SCENARIOS`. A problem raises ``ValueError``
    naming the flag, the file and the entry (``[i].uavs[j].position``)."""
    path = Path(path)
    data = _read_json(path, flag, MAX_LIST_FILE_BYTES)
    entries = data if isinstance(data, list) else [data]
    if not entries:
        raise ValueError(f"{flag} {path}: the list holds no scenario")
    if len(entries) > MAX_SCENARIOS:
        raise ValueError(f"{flag} {path}: {len(entries)} scenarios; at most {MAX_SCENARIOS}")
    out = []
    for i, entry in enumerate(entries):
        where = f"[{i}]." if isinstance(data, list) else ""
        try:
            out.append(check_scenario(scenario_from_dict(entry, name=f"{path.stem}[{i}]"),
                                      config))
        except ValueError as exc:
            raise ValueError(f"{flag} {path}: {where}{exc}") from None
    return out


# The altitude of a planar encounter lifted to 3-D (the paper's altitude-change case flies at
# 10 m). The flight does not depend on it (no ground effect is modelled); it only keeps the
# descending UAV of AC above the ground in plots.
LEVEL_ALTITUDE_M = 10.0


def lift_states(positions_m: np.ndarray, velocities_mps: np.ndarray,
                altitude_m: float = LEVEL_ALTITUDE_M) -> tuple[np.ndarray, np.ndarray]:
    """Planar states (..., 2) as level 3-D ones (..., 3): z = ``altitude_m``, no vertical speed
    (3-D states are returned unchanged). The array form of :func:`lifted`."""
    p = np.asarray(positions_m, dtype=float)
    v = np.asarray(velocities_mps, dtype=float)
    if p.shape[-1] == 3:
        return p, v
    if not np.isfinite(altitude_m):
        raise ValueError(f"altitude_m: must be finite, got {altitude_m!r}")
    return (np.concatenate([p, np.full((*p.shape[:-1], 1), float(altitude_m))], axis=-1),
            np.concatenate([v, np.zeros((*v.shape[:-1], 1))], axis=-1))


def lifted(scenario: Scenario, altitude_m: float = LEVEL_ALTITUDE_M) -> Scenario:
    """A planar scenario as a level 3-D one: every UAV at ``altitude_m``, no vertical speed
    (a 3-D scenario is returned unchanged). AC (eqs. 26–28) needs the third axis."""
    if scenario.dim == 3:
        return scenario
    p, v = lift_states(scenario.positions_m, scenario.velocities_mps, altitude_m)
    return Scenario(p, v, name=scenario.name)


def _meeting(speed_a_mps: float, heading_a_deg: float, speed_b_mps: float,
             heading_b_deg: float, name: str, meet_s: float = 5.0,
             offset_m: tuple[float, float] = (0.0, 0.0)) -> Scenario:
    """Two UAVs on straight paths through the origin at ``meet_s``; B shifted by ``offset_m``."""
    v = np.array([[speed * np.cos(np.deg2rad(h)), speed * np.sin(np.deg2rad(h))]
                  for speed, h in ((speed_a_mps, heading_a_deg), (speed_b_mps, heading_b_deg))])
    v = np.round(v, 12) + 0.0  # clean 1e-16 residue of cos/sin so tie rules see exact values
    p = -v * meet_s
    p[1] += offset_m
    return Scenario(p + 0.0, v, name=name)


def _passing(speed_a_mps: float, speed_b_mps: float, approach_angle_deg: float,
             miss_m: float, name: str, t_col_s: float = 5.0, altitude_m: float = LEVEL_ALTITUDE_M,
             config: TraceConfig = DEFAULT_CONFIG) -> Scenario:
    """A 3-D pair at one altitude: A flies along +x, B at ``approach_angle_deg`` to A's
    heading (eq. 1), their straight paths pass ``miss_m`` apart (d_min, eq. 3) and close to
    d_col at exactly ``t_col_s`` (eq. 4); the closest approach is near the origin."""
    heading_b = np.deg2rad(approach_angle_deg)
    v = np.array([[speed_a_mps, 0.0, 0.0],
                  [speed_b_mps * np.cos(heading_b), speed_b_mps * np.sin(heading_b), 0.0]])
    w = v[1] - v[0]
    closing_mps = float(np.linalg.norm(w))
    across = np.array([-w[1], w[0], 0.0]) / closing_mps
    # From d_col to the closest approach the pair covers sqrt(d_col² − d_min²) of relative path.
    t_min_s = t_col_s + np.sqrt(config.d_col_m ** 2 - miss_m ** 2) / closing_mps
    p_a = np.array([0.0, 0.0, altitude_m]) - v[0] * t_min_s
    p_b = p_a + miss_m * across - w * t_min_s
    return Scenario(np.stack([p_a, p_b]), v, name=name)


def _converging(specs: tuple[tuple[float, float, tuple[float, float], float], ...],
                name: str) -> Scenario:
    """2-D UAVs on straight paths: each (speed m/s, heading deg, point m, time s) passes its
    point at its time."""
    p, v = [], []
    for speed, heading_deg, point, at_s in specs:
        h = np.deg2rad(heading_deg)
        vel = np.round(speed * np.array([np.cos(h), np.sin(h)]), 12) + 0.0
        v.append(vel)
        p.append(np.asarray(point, dtype=float) - vel * at_s)
    return Scenario(np.array(p) + 0.0, np.array(v), name=name)


# The paper's 4-UAV case (§5.2.2, Fig. 17) gives no states, only that the original paths pass
# within 0.31 m. Ours: four UAVs converging on the origin around t = 5 s from the four
# compass quarters at 2.5-4 m/s; A and C exactly head-on 0.31 m apart (the closest pair), the
# other five pairs 0.38-1.23 m apart, all six pairs predicted to collide (t_col 4.1-4.7 s).
PAPER_4UAV_SPECS = ((3.0, 0.0, (0.0, 0.0), 5.0), (3.5, 90.0, (0.8, 0.0), 5.1),
                    (2.5, 180.0, (0.0, 0.31), 5.0), (4.0, 225.0, (-0.5, -0.6), 4.9))

# Built-in encounters; each closes inside d_col shortly before t = 5 s (the DoE's t_col).
BUILTIN = {
    # Head-on at 4 m/s each, B offset 0.5 m sideways: they would pass 0.5 m apart.
    "head-on": _meeting(4.0, 0.0, 4.0, 180.0, "head-on", offset_m=(0.0, 0.5)),
    # 90° crossing at 5 m/s each.
    "crossing": _meeting(5.0, 0.0, 5.0, 90.0, "crossing"),
    # Near-parallel overtaking: 6 m/s catching up on 3 m/s, headings 20° apart.
    "overtaking": _meeting(6.0, 0.0, 3.0, 20.0, "overtaking"),
    # The paper's altitude-change case (§5.2.1, Fig. 16), in 3-D: 146.3° at 1.07 and 1.29 m/s,
    # straight paths 0.56 m apart (the paper gives no initial states; t_col = 5 s as in the DoE).
    "paper-ac": _passing(1.07, 1.29, 146.3, 0.56, "paper-ac"),
    # The paper's 4-UAV mixed maneuver (§5.2.2), as designed above.
    "paper-4uav": _converging(PAPER_4UAV_SPECS, "paper-4uav"),
}
