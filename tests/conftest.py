import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


def pytest_addoption(parser):
    parser.addoption(
        "--very-slow", action="store_true", help="also run the tests marked very_slow (make test-slow)"
    )


def pytest_collection_modifyitems(config, items):
    """Tests marked very_slow (a whole DAG beyond the smoke one) are skipped unless --very-slow."""
    if config.getoption("--very-slow"):
        return
    skip = pytest.mark.skip(reason="very slow (a whole DAG): make test-slow, or pytest --very-slow")
    for item in items:
        if "very_slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One intra-op thread: with a busy second core, two OpenMP threads run ~15x slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
