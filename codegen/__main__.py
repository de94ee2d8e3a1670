"""``python -m codegen [--models DIR] [--policy NAME] [--out DIR] [--check]`` (docs/onboard.md)."""

from __future__ import annotations

import argparse
import filecmp
import sys
import tempfile
from pathlib import Path

from codegen.generate import DATA_FILE, FIXED_FILES, DecisionSpec, generate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m codegen", description=__doc__)
    parser.add_argument("--models", type=Path, default=None,
                        help="model directory (default: the committed default set, "
                        "trace_ocp/learn/models-bp-tcol)")
    parser.add_argument("--policy", default=None, type=str.lower,
                        help="decision policy compiled in: paper or robust (default: the "
                        "default policy, trace_ocp.decide.policy.DEFAULT_POLICY)")
    parser.add_argument("--out", type=Path, default=Path("generated"),
                        help="output directory (default: generated)")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if --out differs from a fresh generation")
    args = parser.parse_args(argv)
    from trace_ocp.decide.policy import DEFAULT_POLICY, POLICIES
    from trace_ocp.learn.models import DecisionModels
    from trace_ocp.learn.persist import DEFAULT_MODEL_DIR

    if args.policy is not None and args.policy not in POLICIES:
        print(f"codegen: --policy: must be one of {', '.join(sorted(POLICIES))}, got "
              f"{args.policy!r}", file=sys.stderr)
        return 2
    try:
        models = DecisionModels.load(args.models)
    except ValueError as exc:
        print(f"codegen: {exc}", file=sys.stderr)
        return 2
    directory = DEFAULT_MODEL_DIR if args.models is None else Path(args.models)
    root = DEFAULT_MODEL_DIR.parents[2]
    resolved = directory.resolve()
    source = (resolved.relative_to(root).as_posix() if resolved.is_relative_to(root)
              else str(directory))
    policy = DEFAULT_POLICY if args.policy is None else POLICIES[args.policy]
    spec = DecisionSpec.from_models(models, source, policy)
    if not args.check:
        for path in generate(spec, args.out):
            print(path)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        generate(spec, tmp)
        differ = [rel for rel in (*FIXED_FILES, DATA_FILE)
                  if not (args.out / rel).is_file()
                  or not filecmp.cmp(Path(tmp) / rel, args.out / rel, shallow=False)]
    if differ:
        print(f"codegen: {args.out} is not what `python -m codegen` generates: "
              f"{', '.join(differ)} differ; regenerate and commit", file=sys.stderr)
        return 1
    print(f"codegen: {args.out} is up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
