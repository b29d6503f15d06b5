"""One log line per finished stage, with its wall time.

A stage logs when it finishes, not when it starts: a command that stops at a bad input prints its
one error line and nothing before it (progress bars show the long loops while they run).
"""

import contextlib
import logging
import time
from collections.abc import Iterator

LOG = logging.getLogger("alter")
if not LOG.handlers:
    _handler = logging.StreamHandler()
    _handler.setFormatter(logging.Formatter("%(asctime)s alter %(levelname)s %(message)s", "%H:%M:%S"))
    LOG.addHandler(_handler)
    LOG.setLevel(logging.INFO)


@contextlib.contextmanager
def stage(what: str) -> Iterator[None]:
    """Log `what`, with the elapsed wall time, when it finishes (nothing if it raises)."""
    start = time.perf_counter()
    yield
    LOG.info("%s done in %.1f s", what, time.perf_counter() - start)
