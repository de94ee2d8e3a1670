"""``python -m trace_ocp``."""

import sys

try:
    from trace_ocp.cli import main
except KeyboardInterrupt:  # Ctrl-C while the CLI is imported: one line too (cli docstring)
    sys.stderr.write("interrupted\n")
    sys.exit(130)

sys.exit(main())
