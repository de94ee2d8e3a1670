"""The generated C library builds as firmware code must: strict C99, no heap, no mutable
globals, libm only, model data within 128 KB in the float build (issue #10)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from trace_ocp.decide.onboard import GENERATED_DIR

# Symbols the objects may import: libm, and the string functions the compiler may emit.
ALLOWED_UNDEFINED = {"sqrt", "sqrtf", "fabs", "fabsf", "exp", "expf", "tanh", "tanhf", "cos",
                     "cosf", "sin", "sinf", "atan2", "atan2f", "frexp", "frexpf", "ldexp",
                     "ldexpf", "pow", "powf", "sincos", "sincosf", "memset", "memcpy"}
# (gcc fuses sin and cos of one angle into libm's sincos.)
MODEL_DATA_LIMIT_BYTES = 128 * 1024


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} is not installed")
    return path


@pytest.fixture(scope="module", params=["double", "float", "float-half"])
def build(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The library and the example built by the Makefile: double, float, and float with the
    MLP weights stored as IEEE half patterns (WEIGHTS=half, the Cortex-M4 build)."""
    make = _tool("make")
    _tool("cc")
    precision, _, weights = request.param.partition("-")
    src = tmp_path_factory.mktemp(f"gen-{request.param}") / "generated"
    shutil.copytree(GENERATED_DIR, src)
    proc = subprocess.run([make, "-s", f"PRECISION={precision}", f"WEIGHTS={weights or 'real'}",
                           "all"], cwd=src, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr  # -std=c99 -Wall -Wextra -Werror -pedantic
    example = subprocess.run([str(src / "build" / "example")], capture_output=True, text=True,
                             check=False)
    assert example.returncode == 0, example.stdout
    assert "reciprocal: yes" in example.stdout
    return src / "build"


def _symbols(obj: Path) -> list[tuple[str, str]]:
    out = subprocess.run([_tool("nm"), str(obj)], capture_output=True, text=True, check=True)
    rows = []
    for line in out.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2:
            rows.append((parts[-2], parts[-1]))
    return rows


# Sections where data objects may live: read-only data, and relocated read-only data (const
# structs holding pointers, which position-independent code places there; RELRO).
READ_ONLY = (".rodata", ".data.rel.ro")


def test_no_mutable_globals_no_heap(build: Path) -> None:
    objs = sorted(build.glob("*.o"))
    assert len(objs) == len(list((GENERATED_DIR / "src").glob("*.c")))
    defined = {name for obj in objs for kind, name in _symbols(obj) if kind != "U"}
    for obj in objs:
        for kind, name in _symbols(obj):
            assert kind not in "BbC", f"{obj.name}: zero-initialised global {name} ({kind})"
            if kind == "U":
                assert name in ALLOWED_UNDEFINED | defined, f"{obj.name}: imports {name}"
        table = subprocess.run([_tool("objdump"), "-t", str(obj)], capture_output=True,
                               text=True, check=True).stdout
        for line in table.splitlines():
            m = re.match(r"^[0-9a-f]+\s.{7}O\s+(\S+)\s+[0-9a-f]+\s+(\S+)$", line)
            if m:
                section, name = m.groups()
                assert section.startswith(READ_ONLY), f"{obj.name}: {name} in {section}"


def test_model_data_size(build: Path) -> None:
    out = subprocess.run([_tool("size"), "-A", str(build / "trace_data.o")],
                         capture_output=True, text=True, check=True).stdout
    data = sum(int(m.group(2)) for m in re.finditer(r"^(\.rodata\S*|\.data\S*)\s+(\d+)", out,
                                                     re.MULTILINE))
    assert 0 < data <= MODEL_DATA_LIMIT_BYTES, out


HARNESS_DIR = Path(__file__).resolve().parent.parent / "codegen" / "harness"


@pytest.mark.parametrize("precision", ["double", "float"])
def test_mlp_tanh_matches_libm(precision: str, tmp_path: Path) -> None:
    """The MLPs' own tanh (trace_models.c, no libm; vectorized over a layer) against a long
    double reference and libm's tanh: within 1.5 ulp of the reference (libm: ~2.2) and 2 ulp of
    libm, on special values and 4e5 points log-uniform in magnitude from 1e-30 to 40."""
    cc = _tool("cc")
    real = np.float64 if precision == "double" else np.float32
    rng = np.random.default_rng(0)
    mag = np.concatenate([10.0 ** rng.uniform(-30, np.log10(40.0), 200_000),
                          rng.uniform(0.0, 22.0, 200_000)])
    special = [0.0, 1e-300, 5e-324, 1e-8, 0.5, 0.625, np.nextafter(0.625, 0), 1.0, 9.0, 9.5,
               19.06, 19.5, 20.0, 354.0, 400.0, 1e300, np.inf]
    with np.errstate(over="ignore"):  # 1e300 becomes inf in float
        x = np.concatenate([mag * rng.choice([-1.0, 1.0], mag.size), special,
                            -np.array(special), [np.nan]]).astype(real)
    src, out, exe = tmp_path / "in.bin", tmp_path / "out.bin", tmp_path / "tanh_check"
    with open(src, "wb") as fh:
        np.array([x.size], dtype=np.int32).tofile(fh)
        x.tofile(fh)
    subprocess.run([cc, "-O3", "-std=c99", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror",
                    *(["-DTRACE_FLOAT"] if precision == "float" else []),
                    f"-I{GENERATED_DIR / 'include'}", f"-I{GENERATED_DIR / 'src'}",
                    str(HARNESS_DIR / "tanh_check.c"), "-lm", "-o", str(exe)], check=True)
    subprocess.run([str(exe), str(src), str(out)], check=True)
    got = np.fromfile(out, dtype=real)
    mine, libm = got[:x.size], got[x.size:]
    assert np.isnan(mine[-1]) and np.isnan(libm[-1])
    x, mine, libm = x[:-1], mine[:-1], libm[:-1]
    ref = np.tanh(x.astype(np.longdouble))
    # One ulp of the reference in this precision (2^(e - p) for |ref| in [2^(e-1), 2^e)).
    digits = np.finfo(real).nmant + 1
    ulp = np.ldexp(np.longdouble(1.0), np.frexp(ref)[1] - digits)
    ulp = np.maximum(ulp, np.longdouble(np.finfo(real).smallest_subnormal))
    assert np.max(np.abs(mine - ref) / ulp) <= 1.5
    assert np.max(np.abs(mine.astype(np.longdouble) - libm) / ulp) <= 2.0
    np.testing.assert_array_equal(np.signbit(mine), np.signbit(libm))  # also of zeros


@pytest.mark.parametrize("precision", ["double", "float"])
def test_half_conversions_exact(precision: str, tmp_path: Path) -> None:
    """Both binary16 conversions of the MLP weights (trace_internal.h TRACE_HALF_CONSTANT, the
    initialisers' compile-time values; trace_models.c half_value, the conversion on use of
    -DTRACE_HALF_WEIGHTS) give numpy's float16 value bit for bit on every finite pattern
    (subnormals and -0 included). Infinity and NaN are never written (finite weights only)."""
    exe, out = tmp_path / "half_check", tmp_path / "out.bin"
    subprocess.run([_tool("cc"), "-O2", "-std=c99", "-ffp-contract=off", "-Wall", "-Wextra",
                    "-Werror", "-pedantic", "-DTRACE_HALF_WEIGHTS",
                    *(["-DTRACE_FLOAT", "-Wdouble-promotion"] if precision == "float" else []),
                    f"-I{GENERATED_DIR / 'include'}", f"-I{GENERATED_DIR / 'src'}",
                    str(HARNESS_DIR / "half_check.c"), "-lm", "-o", str(exe)], check=True)
    subprocess.run([str(exe), str(out)], check=True)
    raw = np.fromfile(out, dtype=np.uint8)
    on_use = raw[:65536 * 4].view(np.float32)
    constant = raw[65536 * 4:].view(np.float64)
    half = np.arange(65536, dtype=np.uint32).astype(np.uint16).view(np.float16)
    finite = np.isfinite(half)
    assert finite.sum() == 65536 - 2 * 1024  # the exponent-31 patterns: +-inf and NaN
    np.testing.assert_array_equal(on_use[finite].view(np.uint32),
                                  half[finite].astype(np.float32).view(np.uint32))
    np.testing.assert_array_equal(constant[finite].view(np.uint64),
                                  half[finite].astype(np.float64).view(np.uint64))
