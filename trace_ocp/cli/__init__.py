"""Command line: ``python -m trace_ocp fly|solve|campaign|dataset|train|half|decide|evaluate``.

Bad input of any kind ends with one line on stderr naming the problem and exit status 2.
One module per family of subcommands: :mod:`.encounter` (fly, solve), :mod:`.campaign`
(campaign, dataset), :mod:`.learned` (train, half, decide, evaluate), on :mod:`.common`; this
module parses, dispatches, writes ``--json`` and turns every refusal, signal and failed standard
stream into one line (README "Command line"):

* Ctrl-C (SIGINT) at any moment from the import of this module on, the seconds of the
  start-up's imports included: one line, exit 130; SIGTERM: one line, exit 143 (128 + the
  signal, the shell's convention). The subcommand modules are therefore imported inside
  :func:`main`, not when this module is (their names stay importable from here, on first
  use). Only the interpreter's own start-up before it (~0.1 s) is Python's to report. Rarely
  (about 1 in 20 interrupts landing in numpy's or numba's imports) the process still ends by
  SIGINT after its line and exit(130), which the shell reports as 130 as well; not understood.
* stdout that cannot be written (``> /dev/full``, closed with ``>&-``): ``error: stdout: …``
  on stderr, exit 2. A reader that leaves early (``| head -1``) is no error: the command ends
  quietly with the status it would have had (0), as ``--json`` and the database are complete.
* stderr that cannot be written (closed with ``2>&-``, full, a broken pipe): every line meant
  for it (the refusal, the progress bar, warnings) is dropped, the exit status stays.
* A standard descriptor closed at start is reopened on /dev/null first, so that no file the
  command opens (a campaign's database, a model) can take its number and receive output.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import io
import math
import os
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Any, TextIO

__all__ = ["EXIT_INTERRUPTED", "EXIT_TERMINATED", "EXIT_USAGE", "MANEUVER_FLAGS",
           "NEGATIVE_NUMBER", "SOLVER_CHOICES", "STRATEGY_CHOICES", "Terminated",
           "build_parser", "campaign_summary", "dataset_summary", "decide_summary",
           "evaluate_summary", "fly_summary", "half_summary", "json_safe", "main",
           "run_campaign", "run_dataset", "run_decide", "run_evaluate", "run_fly", "run_half",
           "run_solve", "run_train", "solve_summary", "train_summary"]

# Names re-exported from the subcommand modules, imported on first use (PEP 562) so that
# importing this module (``python -m trace_ocp`` does, before main) is quick.
_EXPORTS = {
    "EXIT_USAGE": "common", "NEGATIVE_NUMBER": "common", "Parser": "common",
    "MANEUVER_FLAGS": "encounter", "SOLVER_CHOICES": "encounter",
    "STRATEGY_CHOICES": "encounter", "fly_summary": "encounter", "run_fly": "encounter",
    "run_solve": "encounter", "solve_summary": "encounter",
    "campaign_summary": "campaign", "dataset_summary": "campaign", "run_campaign": "campaign",
    "run_dataset": "campaign",
    "decide_summary": "learned", "evaluate_summary": "learned", "run_decide": "learned",
    "run_evaluate": "learned", "run_train": "learned", "train_summary": "learned",
    "run_half": "learned", "half_summary": "learned",
}
# Each subcommand's (run, summary) by name, looked up in this module when it runs, so that a
# test's monkeypatch of ``cli.run_fly`` is the one called.
COMMANDS = {"fly": ("run_fly", "fly_summary"), "solve": ("run_solve", "solve_summary"),
            "campaign": ("run_campaign", "campaign_summary"),
            "dataset": ("run_dataset", "dataset_summary"),
            "train": ("run_train", "train_summary"),
            "half": ("run_half", "half_summary"),
            "decide": ("run_decide", "decide_summary"),
            "evaluate": ("run_evaluate", "evaluate_summary")}

# Exit status after Ctrl-C and after SIGTERM (128 + the signal, the shell's convention).
EXIT_INTERRUPTED = 128 + signal.SIGINT
EXIT_TERMINATED = 128 + signal.SIGTERM


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def build_parser() -> argparse.ArgumentParser:
    from trace_ocp.cli import campaign, encounter, learned
    from trace_ocp.cli.common import Parser

    parser = Parser(prog="python -m trace_ocp",
                    description="Reciprocal collision avoidance between quadrotors (TRACE).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    encounter.add_parsers(sub)
    campaign.add_parsers(sub)
    learned.add_parsers(sub)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that it unwinds like Ctrl-C: a campaign keeps
    every stored encounter, shuts its local cluster down, and resumes on the next run."""


def _on_sigterm(signum: int, frame: object) -> None:
    # One termination is enough: a second SIGTERM must not break the shutdown half-way.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated


def json_safe(value: object) -> object:
    """``value`` with every non-finite float replaced by None: JSON has no inf or NaN, and a
    bare ``Infinity`` in the output is not valid JSON (``json.dumps`` would write one)."""
    if isinstance(value, float):  # result.finite_or_none, without importing numpy here
        return float(value) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


class StdoutError(Exception):
    """The summary could not be written to stdout (its errno)."""

    def __init__(self, code: int) -> None:
        super().__init__(os.strerror(code))
        self.errno = code


def _silence(stream: TextIO | None) -> None:
    """Point the descriptor of a failed standard stream at /dev/null: what is still buffered
    then flushes there at exit, where Python would otherwise report the failure again
    ("Exception ignored …") and exit 120. A stream without a descriptor (a test's capture)
    is left alone."""
    try:
        fd = stream.fileno() if stream is not None else -1
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation: both of the last
        return
    if fd in (1, 2):
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, fd)
        os.close(null)


def _reopen_closed() -> set[int]:
    """Reopen each closed standard descriptor (0, 1, 2) on /dev/null; returns which were."""
    closed = set()
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)
            if null != fd:
                os.dup2(null, fd)
                os.close(null)
            closed.add(fd)
    return closed


class _QuietStderr(io.TextIOBase):
    """sys.stderr for one command: a write that fails (full, closed, broken pipe) drops this
    and every later line instead of raising inside the command (a progress bar must not end a
    campaign); the rest is the wrapped stream's."""

    def __init__(self, stream: TextIO | None) -> None:
        super().__init__()
        self.stream = stream
        self.failed = stream is None

    def write(self, text: str) -> int:
        if not self.failed:
            try:
                self.stream.write(text)
            except (OSError, ValueError):
                self._fail()
        return len(text)

    def flush(self) -> None:
        if not self.failed:
            try:
                self.stream.flush()
            except (OSError, ValueError):
                self._fail()

    def _fail(self) -> None:
        self.failed = True
        _silence(self.stream)

    def writable(self) -> bool:
        return True

    def isatty(self) -> bool:
        return not self.failed and self.stream.isatty()

    def fileno(self) -> int:
        if self.stream is None:
            raise io.UnsupportedOperation("stderr is closed")
        return self.stream.fileno()

    def __getattr__(self, name: str) -> Any:  # encoding, errors, buffer, …
        return getattr(self.stream, name)


class _Streams:
    """The command's view of stdout and stderr (module docstring)."""

    def __init__(self, in_main_thread: bool) -> None:
        closed = _reopen_closed() if in_main_thread else set()
        self.stdout_closed = 1 in closed or sys.stdout is None
        self.saved = sys.stderr
        self.stderr = _QuietStderr(None if 2 in closed else sys.stderr)
        # Only the main thread swaps the global hooks (another thread's main() would
        # otherwise restore them under this one's feet).
        self.installed = in_main_thread
        self.saved_hook = sys.unraisablehook
        self.swallowed_interrupt = False
        if in_main_thread:
            sys.stderr = self.stderr
            sys.unraisablehook = self._unraisable

    def _unraisable(self, unraisable: Any) -> None:
        # A Ctrl-C that lands in a callback from C (llvmlite's, while numba compiles on a cold
        # cache) cannot propagate: Python prints it as "Exception ignored …" and goes on. It
        # is kept here instead, and the command ends as interrupted when its work returns.
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            self.swallowed_interrupt = True
        else:
            self.saved_hook(unraisable)

    def out(self, text: str) -> None:
        """``text`` and a newline on stdout, flushed; a failure raises :class:`StdoutError`."""
        if self.stdout_closed:
            raise StdoutError(errno.EBADF)
        try:
            print(text, file=sys.stdout)
        except OSError as exc:
            _silence(sys.stdout)
            raise StdoutError(exc.errno or errno.EIO) from None
        self.flush()

    def flush(self) -> None:
        """Flush stdout (the data may sit in its buffer until now: /dev/full fails here)."""
        if self.stdout_closed:
            return
        try:
            sys.stdout.flush()
        except OSError as exc:
            _silence(sys.stdout)
            raise StdoutError(exc.errno or errno.EIO) from None

    def err(self, line: str) -> None:
        """One line on stderr, or nothing when it cannot be written."""
        self.stderr.write(line + "\n")
        self.stderr.flush()

    def restore(self) -> None:
        if self.installed and sys.stderr is self.stderr:
            sys.stderr = self.saved
        if self.installed and sys.unraisablehook == self._unraisable:
            sys.unraisablehook = self.saved_hook


def main(argv: Sequence[str] | None = None) -> int:
    in_main_thread = threading.current_thread() is threading.main_thread()
    streams = _Streams(in_main_thread)
    previous = {}
    if in_main_thread:
        previous = {signal.SIGTERM: signal.signal(signal.SIGTERM, _on_sigterm),
                    signal.SIGINT: signal.getsignal(signal.SIGINT)}
    try:
        return _main(argv, streams)
    except KeyboardInterrupt as exc:
        # Here and not in _main: the imports of a cold start take seconds and are covered too.
        if in_main_thread:  # a second Ctrl-C must not cut the one line short
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        # One line, no traceback; a campaign keeps every encounter it stored and resumes.
        what = "terminated" if isinstance(exc, Terminated) else "interrupted"
        streams.err(f"{what} (a campaign resumes when the same command is run again)")
        return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        streams.restore()


def _main(argv: Sequence[str] | None, streams: _Streams) -> int:
    import json

    from trace_ocp.cli.common import EXIT_USAGE
    from trace_ocp.files import write_text

    module = sys.modules[__name__]
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as exc:  # --help, written (common.Parser._print_message)
            streams.flush()
            return exc.code if isinstance(exc.code, int) else EXIT_USAGE
        except OSError as exc:  # --help could not be written
            _silence(sys.stdout)
            raise StdoutError(exc.errno or errno.EIO) from None
        run, summary = (getattr(module, name) for name in COMMANDS[args.command])
        result = run(args)
        if streams.swallowed_interrupt:
            raise KeyboardInterrupt
        if args.json_out is not None:
            write_text(args.json_out, json.dumps(json_safe(result), allow_nan=False),
                       flag="--json")
        streams.out(summary(result))
    except ValueError as exc:
        streams.err(f"error: {exc}")
        return EXIT_USAGE
    except StdoutError as exc:
        if exc.errno == errno.EPIPE:
            return 0  # the reader went away (`fly | head -3`): it has what it wanted
        streams.err(f"error: stdout: {exc}")
        return EXIT_USAGE
    return 0
