"""Linking generated/ into a firmware project the two ways docs/onboard.md "Linking into
firmware" shows: its CMake and Make snippets, read from the page as written, build around the
example's main.c and run (the two UAVs' decisions reciprocal)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GENERATED = ROOT / "generated"
DOC = ROOT / "docs" / "onboard.md"
# The path the snippets give the library; the test puts the checkout's generated/ there.
DOC_TRACE_DIR = "third_party/trace-ocp/generated"


def snippet(language: str) -> str:
    """The one fenced block of ``language`` in docs/onboard.md."""
    blocks = re.findall(rf"```{language}\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) == 1, f"docs/onboard.md: expected one {language} block, got {len(blocks)}"
    return blocks[0]


def _project(tmp_path: Path, name: str, text: str) -> Path:
    project = tmp_path / "project"
    project.mkdir()
    (project / name).write_text(text.replace(DOC_TRACE_DIR, str(GENERATED)))
    shutil.copy(GENERATED / "examples" / "main.c", project / "main.c")
    return project


def _run(cmd: list[str], cwd: Path) -> str:
    run = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    return run.stdout


@pytest.mark.skipif(shutil.which("cmake") is None, reason="cmake is not installed")
def test_cmake_snippet_builds_the_float_firmware(tmp_path):
    project = _project(tmp_path, "CMakeLists.txt", snippet("cmake"))
    _run(["cmake", "-S", ".", "-B", "build", "-DTRACE_FLOAT=ON"], project)
    _run(["cmake", "--build", "build"], project)
    out = _run([str(project / "build" / "firmware")], project)
    assert "float build" in out and "reciprocal: yes" in out


@pytest.mark.skipif(shutil.which("make") is None or shutil.which("cc") is None,
                    reason="make or cc is not installed")
def test_make_snippet_builds_the_double_firmware(tmp_path):
    project = _project(tmp_path, "Makefile", snippet("make"))
    _run(["make", f"TRACE_DIR={GENERATED}"], project)
    out = _run([str(project / "firmware")], project)
    assert "double build" in out and "reciprocal: yes" in out
