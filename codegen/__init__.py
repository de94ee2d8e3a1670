"""Generator of the onboard C library ``generated/`` from the committed decision models.

``python -m codegen`` (from the repository root) regenerates ``generated/``; ``--check`` fails
when the committed directory differs from what the generator writes (CI). docs/onboard.md.
"""
