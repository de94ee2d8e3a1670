"""The wheel carries what an installed copy needs: every committed model set
(trace_ocp/learn/models, models-ac, models-bp), the onboard C library generated/ (as
trace_ocp/generated, setup.py), codegen and its C sources, and the SPDX licence metadata.

The wheel is built once per run, from a copy of the sources (so no build/ or *.egg-info is left
in the checkout and none from an earlier build leaks in), without build isolation, index or
dependencies: no network.
"""

from __future__ import annotations

import email
import shutil
import subprocess
import sys
import zipfile
from importlib.metadata import version
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# What the build reads; anything else in the checkout (data/, docs/, tests/) stays out.
SOURCES = ("pyproject.toml", "setup.py", "README.md", "LICENSE", "trace_ocp", "codegen",
           "generated")
# Committed files that must be inside the wheel, and where: checkout prefix → wheel prefix.
SHIPPED = {"trace_ocp/learn/models": "trace_ocp/learn/models",
           "generated/": "trace_ocp/generated/",
           "codegen/c/": "codegen/c/"}


def _setuptools_major() -> int:
    return int(version("setuptools").split(".")[0])


def _committed(prefix: str) -> list[str]:
    """The files under ``prefix`` that git tracks (every file there outside a git checkout)."""
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z", "--", f"{prefix}*"],
                             capture_output=True, check=True, text=True).stdout
        files = [f for f in out.split("\0") if f]
    except (OSError, subprocess.CalledProcessError):
        files = []
    if not files:  # a source tree without git (an unpacked sdist)
        base = ROOT / Path(prefix).parent
        files = [p.relative_to(ROOT).as_posix() for p in base.rglob("*")
                 if p.is_file() and p.relative_to(ROOT).as_posix().startswith(prefix)]
    return sorted(f for f in files if "__pycache__" not in f)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    if _setuptools_major() < 77:
        pytest.skip(f"setuptools {version('setuptools')} < 77 cannot build the SPDX licence "
                    "(pip install -e '.[test]' installs a newer one)")
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name,
                            ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            src.mkdir(exist_ok=True)
            shutil.copy2(path, src / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps",
                    "--no-build-isolation", "--no-index", "-q", "-w", str(tmp / "dist")],
                   check=True, capture_output=True, timeout=300)
    (found,) = (tmp / "dist").glob("trace_ocp-*.whl")
    return found


def test_wheel_carries_every_model_set_generated_and_codegen(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for prefix, inside in SHIPPED.items():
        files = _committed(prefix)
        if prefix.startswith("trace_ocp/learn"):
            files = [f for f in files if not f.endswith(".py")]  # the modules beside them
        assert files, prefix
        missing = [f for f in files if inside + f[len(prefix):] not in names]
        assert not missing, f"not in the wheel: {missing}"
    sets = {Path(f).parts[2] for f in _committed("trace_ocp/learn/models")
            if len(Path(f).parts) > 3}
    assert {"models", "models-ac", "models-bp"} <= sets


def test_wheel_metadata_licence_and_entry_point(wheel):
    with zipfile.ZipFile(wheel) as z:
        dist_info = next(n.split("/")[0] for n in z.namelist() if n.endswith(".dist-info/WHEEL"))
        meta = email.message_from_bytes(z.read(f"{dist_info}/METADATA"))
        entry_points = z.read(f"{dist_info}/entry_points.txt").decode()
        licence = z.read(f"{dist_info}/licenses/LICENSE").decode()
    assert meta["License-Expression"] == "MIT"
    assert meta.get_all("License-File") == ["LICENSE"]
    assert meta["License"] is None  # the SPDX expression replaces the free-text field
    assert licence.startswith("MIT License")
    assert "trace-ocp = trace_ocp.cli:main" in entry_points


def test_installed_copy_finds_its_c_library_and_regenerates_it(wheel, tmp_path):
    """From the unpacked wheel alone: onboard's sources are the wheel's trace_ocp/generated,
    and ``python -m codegen --check`` regenerates them byte for byte from the wheel's models."""
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    where = subprocess.run([sys.executable, "-c", "import trace_ocp.decide.onboard as o; "
                            "print(o.GENERATED_DIR)"], cwd=site, capture_output=True,
                           text=True, check=True, timeout=120).stdout.strip()
    assert Path(where) == (site / "trace_ocp" / "generated").resolve()
    check = subprocess.run([sys.executable, "-m", "codegen", "--check", "--out", where],
                           cwd=site, capture_output=True, text=True, timeout=300)
    assert check.returncode == 0, check.stderr
