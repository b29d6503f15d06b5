"""Progress bars (alter.logs.progress): counted in their unit, one line per refresh and one final
line in a job log, redrawn in place on a terminal."""

import io

import pytest

import alter.logs as logs


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture
def every_refresh(monkeypatch):
    monkeypatch.setattr(logs, "LOG_INTERVAL_S", 0.0)


def episode_loop(stream, n=3):
    bar = logs.progress(n, "evaluate place_wipe", "episode", stream=stream)
    for i in range(n):
        bar.set_postfix(success=i + 1, refresh=False)
        bar.update(1)
    bar.close()


def test_log_file_gets_one_line_per_count_and_one_final_line(every_refresh):
    stream = io.StringIO()
    episode_loop(stream)
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue()
    assert [line.split("[")[0] for line in lines] == [
        f"evaluate place_wipe: {pct:3d}% {n}/3 episode " for pct, n in [(0, 0), (33, 1), (67, 2), (100, 3)]
    ]
    assert sum("3/3" in line for line in lines) == 1
    assert lines[-1].endswith("success=3]")
    assert "episode/s" in lines[-1] or "s/episode" in lines[-1]


def test_log_file_lines_are_rate_limited():
    stream = io.StringIO()  # the real interval: a fast loop prints its start and its end only
    episode_loop(stream, n=50)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2 and "50/50 episode" in lines[-1]


def test_terminal_redraws_in_place(every_refresh):
    stream = Terminal()
    episode_loop(stream)
    assert "\r" in stream.getvalue() and "3/3" in stream.getvalue() and "episode" in stream.getvalue()


def test_iterable_and_disabled(every_refresh):
    stream = io.StringIO()
    assert list(logs.progress(range(4), "demos place_return", "demo", stream=stream)) == [0, 1, 2, 3]
    assert "4/4 demo" in stream.getvalue().splitlines()[-1]
    quiet = io.StringIO()
    bar = logs.progress(5, "adapt ALTER", "step", disable=True, stream=quiet)
    bar.update(5)
    bar.close()
    assert quiet.getvalue() == ""
