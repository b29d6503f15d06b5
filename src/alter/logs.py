"""One log line per finished stage, with its wall time.

A stage logs when it finishes, not when it starts: a command that stops at a bad input prints its
one error line and nothing before it (progress bars show the long loops while they run). `progress`
is every long loop's bar, counted in its own unit, with one line per refresh in a job log.
"""

import contextlib
import logging
import sys
import time
from collections.abc import Iterator, Sized
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tqdm import tqdm

LOG = logging.getLogger("alter")
if not LOG.handlers:
    _handler = logging.StreamHandler()
    _handler.setFormatter(logging.Formatter("%(asctime)s alter %(levelname)s %(message)s", "%H:%M:%S"))
    LOG.addHandler(_handler)
    LOG.setLevel(logging.INFO)

LOG_INTERVAL_S = 30.0  # a progress line in a job log about this often
LOG_BAR_FORMAT = (
    "{desc}: {percentage:3.0f}% {n_fmt}/{total_fmt} {unit} [{elapsed}<{remaining}, {rate_fmt}{postfix}]"
)


@contextlib.contextmanager
def stage(what: str) -> Iterator[None]:
    """Log `what`, with the elapsed wall time, when it finishes (nothing if it raises)."""
    start = time.perf_counter()
    yield
    LOG.info("%s done in %.1f s", what, time.perf_counter() - start)


class _LineWriter:
    """A stream for tqdm when stderr is not a terminal (a job log): every refresh becomes one line,
    instead of carriage returns that pile up on one line; a line with the same count as the last one
    is dropped (the bar's last update and its close print the same count, with other timings)."""

    def __init__(self, stream: Any):
        self.stream, self.last = stream, ""

    def write(self, text: str) -> None:
        line = text.replace("\r", "").strip()
        count = line.split("[", 1)[0]  # description and n/total, without the timings (LOG_BAR_FORMAT)
        if line and count != self.last:
            self.stream.write(line + "\n")
            self.last = count

    def flush(self) -> None:
        self.stream.flush()


def progress(
    items: "int | Sized", desc: str, unit: str, *, initial: int = 0, disable: bool = False, stream: Any = None
) -> "tqdm":
    """A progress bar over `items` (a count to `update` towards, or a sized iterable to loop over),
    counted in `unit` (episode, step, demo, frame). On a terminal it redraws in place; in a log file it
    writes a line about every LOG_INTERVAL_S seconds, and one final line."""
    from tqdm import tqdm

    iterable = None if isinstance(items, int) else items

    stream = sys.stderr if stream is None else stream
    terminal = hasattr(stream, "isatty") and stream.isatty()
    return tqdm(
        iterable,
        total=items if iterable is None else len(iterable),
        initial=initial,
        desc=desc,
        unit=unit,
        disable=disable,
        dynamic_ncols=terminal,
        bar_format=None if terminal else LOG_BAR_FORMAT,
        mininterval=0.1 if terminal else LOG_INTERVAL_S,
        maxinterval=10.0 if terminal else LOG_INTERVAL_S,  # tqdm's default 10 s would win over the minimum
        file=stream if terminal else _LineWriter(stream),
    )
