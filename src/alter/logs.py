"""One log line per finished stage, with its wall time."""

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
    """Log `what` when it starts and, with the elapsed wall time, when it finishes."""
    LOG.info("%s ...", what)
    start = time.perf_counter()
    yield
    LOG.info("%s done in %.1f s", what, time.perf_counter() - start)
