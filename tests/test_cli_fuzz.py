"""Fuzzing the command line: scenario files and flags against the contract of the README —
exit 0 with valid (strict) JSON, or exit 2 with exactly one line on stderr; never a traceback.

In-process (``cli.main``) to stay fast; one subprocess smoke checks the real entry point.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trace_ocp import cli

ROOT = Path(__file__).resolve().parents[1]
FUZZ_EXAMPLES = 60

special_numbers = st.sampled_from([0, -0.0, 5e-324, 1e-300, 0.5, 4, 14.999999, 15.0,
                                   15.0000001, 16, 1e6, 1e6 + 1, 1e200, 1.7e308, -1e308,
                                   10 ** 400, -(10 ** 400), math.inf, -math.inf, math.nan])
numbers = st.one_of(special_numbers, st.floats(-200, 200), st.floats(allow_nan=True),
                    st.integers(-(10 ** 30), 10 ** 30))
junk = st.recursive(st.none() | st.booleans() | numbers | st.text(max_size=6),
                    lambda inner: st.lists(inner, max_size=4)
                    | st.dictionaries(st.text(max_size=8), inner, max_size=3),
                    max_leaves=10)
vector = st.one_of(st.lists(numbers, min_size=2, max_size=3),
                   st.lists(st.floats(-60, 60), min_size=2, max_size=3), junk)
uav = st.one_of(st.fixed_dictionaries({"position": vector, "velocity": vector},
                                      optional={"velocity_units": junk}),
                st.dictionaries(st.sampled_from(["position", "velocity", "z"]), vector,
                                max_size=3))
# Realistic encounters as well, so that maneuvers are actually flown: a head-on pair with a
# sideways offset, 2-D or 3-D, speeds up to and beyond V_max.
def _head_on(speed: float, offset: float, z: float | None) -> dict:
    def uav(x: float, vx: float, y: float) -> dict:
        p, v = [x, y], [vx, 0.0]
        if z is not None:
            p, v = [*p, z], [*v, 0.0]
        return {"position": p, "velocity": v}
    return {"uavs": [uav(-5.0 * speed, speed, 0.0), uav(5.0 * speed, -speed, offset)]}


head_on = st.builds(_head_on, st.floats(0.0, 16.0), st.floats(-3.0, 3.0),
                    st.one_of(st.none(), st.floats(-50.0, 50.0)))
plausible_uav = st.fixed_dictionaries({
    "position": st.lists(st.floats(-40, 40), min_size=2, max_size=2),
    "velocity": st.lists(st.floats(-9, 9), min_size=2, max_size=2)})
scenario = st.one_of(
    head_on, head_on,
    st.fixed_dictionaries({"uavs": st.lists(uav, max_size=3)}),
    st.fixed_dictionaries({"uavs": st.lists(plausible_uav, min_size=2, max_size=2)}),
    st.fixed_dictionaries({"uavs": st.lists(plausible_uav, min_size=2, max_size=2)},
                          optional={"units": junk}),
    junk)
file_bytes = st.one_of(
    scenario.map(lambda obj: json.dumps(obj, allow_nan=True).encode()),
    scenario.map(lambda obj: b"\xef\xbb\xbf" + json.dumps(obj, allow_nan=True).encode()),
    scenario.map(lambda obj: json.dumps(obj, allow_nan=True).encode("utf-16")),
    st.binary(max_size=40),
    st.integers(1, 5000).map(lambda depth: b"[" * depth + b"]" * depth))
flag_value = st.one_of(numbers.map(repr), st.sampled_from(["-1e9", "-.5", "1e400", "-inf",
                                                           "nan", "abc", "", "--json", "0x10"]))
any_flags = st.lists(st.tuples(st.sampled_from(["--t2", "--delta-v", "--phi-deg", "--psi-deg",
                                                "--strategy", "--bogus"]),
                               st.one_of(flag_value, st.sampled_from(["sc", "dc", "ac", "none",
                                                                      "AC", "xx"]))),
                     max_size=4)
# Mostly well-formed maneuvers (a strategy with its attribute, sometimes t2), values anywhere:
# these get past argparse and exercise the bounds, the envelope and the flights.
ATTRIBUTE_FLAG = {"sc": "--delta-v", "dc": "--phi-deg", "ac": "--psi-deg"}
maneuver_value = st.one_of(st.floats(-1.0, 35.0).map(repr), flag_value)
maneuver_flags = st.builds(
    lambda strategy, value, t2: [("--strategy", strategy), (ATTRIBUTE_FLAG[strategy], value),
                                 *([("--t2", t2)] if t2 is not None else [])],
    st.sampled_from(sorted(ATTRIBUTE_FLAG)), maneuver_value,
    st.one_of(st.none(), st.floats(-1.0, 5.0).map(repr), flag_value))
fly_flags = st.one_of(any_flags, maneuver_flags, maneuver_flags)


def _strict_json(text: str) -> object:
    def refuse(name: str) -> None:
        raise ValueError(f"non-finite {name} in the JSON output")
    return json.loads(text, parse_constant=refuse)


def run_main(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


def check_contract(code: int, err: str, json_path: Path) -> None:
    if code == 0:
        assert err == "", err
        _strict_json(json_path.read_text())
    else:
        assert code == cli.EXIT_USAGE, (code, err)
        assert err.count("\n") == 1 and err.startswith("error: "), err
        assert not json_path.exists()


@settings(max_examples=FUZZ_EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(content=st.one_of(st.none(), file_bytes), flags=fly_flags)
def test_fly_keeps_the_contract_on_any_file_and_flags(content, flags):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.json"
        argv = ["fly", "--json", str(out)]
        if content is not None:
            path = Path(tmp) / "s.json"
            path.write_bytes(content)
            argv += ["--scenario", str(path)]
        for flag, value in flags:
            argv += [flag, value]
        code, _, err = run_main(argv)
        check_contract(code, err, out)


@settings(max_examples=FUZZ_EXAMPLES // 3, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(content=file_bytes, command=st.sampled_from(["solve", "decide"]))
def test_solve_and_decide_keep_the_contract_on_any_file(content, command):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.json"
        path = Path(tmp) / "s.json"
        path.write_bytes(content)
        argv = [command, "--scenario", str(path), "--json", str(out)]
        if command == "solve":
            argv += ["--solver", "boundary"]
        code, _, err = run_main(argv)
        check_contract(code, err, out)


def test_entry_point_smoke_on_hostile_input(tmp_path):
    """The real `python -m trace_ocp`: one line, exit 2, no traceback, for a file and a flag."""
    bad = tmp_path / "bad.json"
    bad.write_text('{"uavs": [{"position": [1e308, 0], "velocity": [1e6, 0]}, '
                   '{"position": [0, 0], "velocity": [-1, 0]}]}')
    for argv in (["fly", "--scenario", str(bad)], ["fly", "--strategy", "dc", "--phi-deg", "-1e9"]):
        proc = subprocess.run([sys.executable, "-m", "trace_ocp", *argv], cwd=ROOT,
                              capture_output=True, text=True, timeout=300, check=False)
        assert proc.returncode == 2
        assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
