"""The generated C library builds as firmware code must: strict C99, no heap, no mutable
globals, libm only, model data within 128 KB in the float build (issue #10)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from trace_ocp.onboard import GENERATED_DIR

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


@pytest.fixture(scope="module", params=["double", "float"])
def build(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    make = _tool("make")
    _tool("cc")
    src = tmp_path_factory.mktemp(f"gen-{request.param}") / "generated"
    shutil.copytree(GENERATED_DIR, src)
    proc = subprocess.run([make, "-s", f"PRECISION={request.param}", "all"], cwd=src,
                          capture_output=True, text=True, check=False)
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
    assert len(objs) == 5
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
