"""A campaign's identity: the code and config it ran with, its DoE, seeds and train/test split
(§3.2, §3.5, Table 3). Pure functions of their arguments (the code version of the installed
sources), so the runner can check a resumed database against what it would create.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.config import TraceConfig

# The strategies a campaign labels by default, and the ones it can: AC (eqs. 26–28) flies the
# planar DoE encounter lifted to a level 3-D one (trace_ocp.scenario.lifted); BP is the bump.
STRATEGIES = ("SC", "DC")
STRATEGY_CHOICES = ("SC", "DC", "AC", "BP")
# Tag mixed into the seed sequences so the PSO seeds and the split never share a stream.
_PSO_SEED_TAG = 0x5053_4F00  # "PSO"
_SPLIT_TAG = 0x5350_4C54     # "SPLT"



@lru_cache(maxsize=1)
def code_version() -> str:
    """``<package version>+src.<12 hex>``: the package version and a hash of every ``.py`` file
    of the installed ``trace_ocp`` package (path and content), so any source edit shows."""
    import trace_ocp

    root = Path(trace_ocp.__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return f"{trace_ocp.__version__}+src.{digest.hexdigest()[:12]}"


def config_dict(config: TraceConfig) -> dict:
    return dataclasses.asdict(config)


def config_hash(config: TraceConfig) -> str:
    """sha256 of the canonical JSON of every config field (nested gains and PSO included)."""
    text = json.dumps(config_dict(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def t_col_range_of(meta: dict[str, Any]) -> list[float]:
    """A campaign's first-sight range [lo, hi] (s) from its ``campaign`` table: the stored
    ``t_col_range_s``, or for a database from before that key the fixed t_col of its config,
    [t_col_doe_s, t_col_doe_s] (the only DoE there was)."""
    if "t_col_range_s" in meta:
        return list(meta["t_col_range_s"])
    t_col = (meta.get("config") or {}).get("t_col_doe_s")
    return [t_col, t_col]


def pso_seed(campaign_seed: int, encounter_id: int) -> int:
    """The PSO seed of one encounter: a pure function of (campaign seed, id), never of the
    schedule (numpy SeedSequence, 32-bit)."""
    seq = np.random.SeedSequence([_PSO_SEED_TAG, int(campaign_seed), int(encounter_id)])
    return int(seq.generate_state(1, dtype=np.uint32)[0])


def n_test_for(n: int, config: TraceConfig) -> int:
    """Test-set size: ``config.doe_n_test`` out of ``doe_n_train + doe_n_test`` (Table 3),
    scaled to n and rounded half up; at least 1 when n ≥ 2 so both sets exist, 0 for n = 1.
    4271 → 425 test, 3846 train."""
    total = config.doe_n_train + config.doe_n_test
    n_test = math.floor(n * config.doe_n_test / total + 0.5)
    if n >= 2:
        n_test = min(max(n_test, 1), n - 1)
    else:
        n_test = 0
    return n_test


def split_labels(n: int, seed: int, config: TraceConfig) -> np.ndarray:
    """The fixed train/test split: a seeded permutation of the ids (numpy SeedSequence of
    (tag, seed)); its first :func:`n_test_for` ids are the test set. Returns (n,) of str."""
    rng = np.random.default_rng(np.random.SeedSequence([_SPLIT_TAG, int(seed)]))
    order = rng.permutation(n)
    labels = np.full(n, "train", dtype=object)
    labels[order[:n_test_for(n, config)]] = "test"
    return labels


SPLIT_RULE = ("seeded permutation of ids (SeedSequence([0x53504C54, seed])); first "
              "round_half_up(n * doe_n_test / (doe_n_train + doe_n_test)) ids (at least 1 "
              "when n >= 2) are 'test', the rest 'train'")


def design_table(encounters: Any) -> np.ndarray:
    """(n, len(DESIGN_COLUMNS)) float array of an EncounterSet, in column order."""
    cols = [encounters.theta_col_deg, encounters.theta_a_deg, encounters.theta_b_deg,
            encounters.speed_a_mps, encounters.speed_b_mps, encounters.approach_angle_deg,
            encounters.closing_speed_mps, encounters.swapped.astype(float),
            encounters.p_a[:, 0], encounters.p_a[:, 1], encounters.v_a[:, 0],
            encounters.v_a[:, 1], encounters.p_b[:, 0], encounters.p_b[:, 1],
            encounters.v_b[:, 0], encounters.v_b[:, 1]]
    return np.ascontiguousarray(np.stack([np.asarray(c, dtype=float) for c in cols], axis=1))


def design_hash(table: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(table, dtype="<f8").tobytes()).hexdigest()

