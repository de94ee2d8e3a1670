"""The packages of the wheel; everything else is declared in pyproject.toml.

``generated/`` (the onboard C library, written by ``python -m codegen`` beside the package so
that it is committed, built and fuzzed where it stands) ships inside the wheel as
``trace_ocp/generated``, where :mod:`trace_ocp.decide.onboard` looks for it in an installed
copy. Mapping a directory into a package is the one thing pyproject.toml's table cannot declare
next to package discovery; ``codegen`` ships too, so that ``python -m codegen`` runs from the
wheel (it writes ``./generated``).
"""

from setuptools import find_namespace_packages, setup

# Namespace discovery: the data directories (learn/models*, codegen/c, generated/src, …) are
# packages of their own to setuptools, listed so that it does not warn that they would be
# skipped; their files are the package-data of pyproject.toml.
PACKAGES = find_namespace_packages(include=["trace_ocp", "trace_ocp.*", "codegen", "codegen.*"])
GENERATED = ["trace_ocp.generated",
             *(f"trace_ocp.generated.{p}" for p in find_namespace_packages("generated"))]

setup(packages=[*PACKAGES, *GENERATED], package_dir={"trace_ocp.generated": "generated"})
