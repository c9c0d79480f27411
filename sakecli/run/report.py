"""What a run says on stderr: stage lines, progress, warnings, the compile notice (--quiet keeps the warnings)."""

import contextlib
import os
import sys
import time

from ..params import word


def say(text, stream=None):
    """Write a line to ``stream`` (stdout), never failing the run: once the reader has gone (``sake run CONFIG
    | head -1``, a closed pipe) the stream is pointed at the null device and the run goes on."""
    stream = stream if stream is not None else sys.stdout
    try:
        print(text, file=stream, flush=True)
    except BrokenPipeError:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, stream.fileno())
            os.close(devnull)
    except ValueError:  # a closed stream object
        pass


class Reporter:
    """Messages and progress on stderr, silent when quiet (a closed stderr ends no run: :func:`say`)."""

    def __init__(self, quiet=False, stream=None):
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self._last = 0.0

    def log(self, message):
        if not self.quiet:
            say(message, self.stream)

    def warn(self, message):
        """A warning about the result: printed even when quiet (``{config.key}`` placeholders as config keys)."""
        say(f"  warning: {word(message, 'config')}", self.stream)

    def progress(self, label, every=2.0):
        """A ``progress(done, total)`` callable printing at most every ``every`` seconds."""
        start = time.perf_counter()
        self._last = start

        def report(done, total):
            now = time.perf_counter()
            if self.quiet or (now - self._last < every and done < total):
                return
            if now - start < every and done >= total:
                return  # quick loops print nothing
            self._last = now
            elapsed = now - start
            rate = done / elapsed if elapsed > 0 else 0.0
            left = (total - done) / rate if rate > 0 else float("nan")
            say(
                f"  {label}: {done}/{total} ({100.0 * done / max(total, 1):.0f}%, {elapsed:.1f} s, "
                f"{rate:,.0f}/s, about {left:.0f} s left)",
                self.stream,
            )

        return report

    def solver_progress(self, every=2.0):
        """Eigensolver events -> stderr lines (the factorization used, then solve counts every few seconds)."""
        last = [time.perf_counter()]

        def report(event, value):
            now = time.perf_counter()
            if event == "factorized":
                self.log(f"  factorized with {value}; Lanczos iterations")
                last[0] = now
            elif now - last[0] >= every:
                self.log(f"  eigensolve: {value} factor solves")
                last[0] = now

        return report


def announce_compilation(reporter):
    """Say once, when this process compiles a kernel numba's cache lacks (a fresh install), that the stage
    times include compiling (:func:`sakecli.cli.compile_kernels.announce_first_compile`)."""
    if not reporter.quiet:
        from ..core.kernels.jit import announce_first_compile

        announce_first_compile(reporter.stream)
