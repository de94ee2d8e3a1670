"""``python -m trace_ocp.cli``, the same as ``python -m trace_ocp``."""

import sys

from trace_ocp.cli import main

sys.exit(main())
