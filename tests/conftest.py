"""Test-session setup shared by every test module."""

import os

# The solver cache (trace_ocp.optimize.ocp.cache) stays off for the suite: no test reads or writes
# the
# user's cache directory, and subprocesses (CLI tests, campaign workers) inherit this. Tests of
# the cache itself point it at a temporary directory.
os.environ["TRACE_OCP_CACHE_DIR"] = "off"
