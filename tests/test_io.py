import pytest

from alter.io import atomic_path, write_json_atomic


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.json"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_replaces_and_keeps_suffix(tmp_path):
    target = tmp_path / "sub" / "out.json"
    write_json_atomic(target, {"a": 1})
    with atomic_path(target) as tmp:
        assert tmp.suffix == ".json" and tmp.parent == target.parent
        tmp.write_text('{"a": 2}')
    assert target.read_text() == '{"a": 2}'
    assert [p.name for p in target.parent.iterdir()] == ["out.json"]


def test_a_killed_writers_temporary_file_goes_with_the_next_write(tmp_path):
    import os
    import subprocess
    import sys

    from alter.io import _HOST, remove_stale_temporaries

    target = tmp_path / "demos.hdf5"
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    dead_pid = int(dead.stdout)  # a process that has ended, as after kill -9
    stale = tmp_path / f".demos.hdf5.{_HOST}-{dead_pid}.abcd1234.hdf5"
    live = tmp_path / f".demos.hdf5.{_HOST}-{os.getppid()}.efgh5678.hdf5"  # a writer still running
    other_host = tmp_path / f".demos.hdf5.elsewhere-{dead_pid}.ijkl9012.hdf5"  # its pid means nothing here
    journal = tmp_path / ".demos.hdf5.episodes.jsonl"
    for path in (stale, live, other_host, journal):
        path.write_text("partial")
    with atomic_path(target) as tmp:
        assert tmp.name.startswith(f".demos.hdf5.{_HOST}-{os.getpid()}.") and tmp.suffix == ".hdf5"
        tmp.write_text("whole")
    assert target.read_text() == "whole" and not stale.exists()
    assert live.exists() and other_host.exists() and journal.exists()
    assert remove_stale_temporaries(target) == []


def test_json_carries_its_checksum_and_a_changed_byte_is_refused(tmp_path):
    import json

    from alter.errors import AlterError
    from alter.io import CHECKSUM_KEY, read_json

    path = tmp_path / "panel.json"
    data = {
        "successes": 3,
        "episodes": 4,
        "per_episode": [{"index": 1, "x": (1, 2)}],
        "rate": 0.1,
        "by_cap": {450: 1, 1200: 2},
    }
    write_json_atomic(path, data)
    assert CHECKSUM_KEY in json.loads(path.read_text())
    assert read_json(path) == json.loads(json.dumps(data))  # tuples as lists, keys as strings
    text = path.read_text()
    path.write_text(text.replace('"successes": 3', '"successes": 4'))
    with pytest.raises(AlterError, match=r"panel\.json: content does not match its content_sha256"):
        read_json(path)
    path.write_text(text[:-10])
    with pytest.raises(AlterError, match=r"panel\.json: not valid JSON .* the file is damaged; rerun"):
        read_json(path)
    path.write_text(json.dumps(data))
    with pytest.raises(
        AlterError, match=r"no content_sha256 \(written by an older alter, or edited by hand\)"
    ):
        read_json(path)


def test_check_writable_creates_nothing(tmp_path):
    from alter.errors import AlterError
    from alter.io import check_writable

    check_writable(tmp_path / "new" / "deeper" / "out.json")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "file").write_text("")
    with pytest.raises(AlterError, match=r"cannot write it: .*file is a file, not a folder"):
        check_writable(tmp_path / "file" / "out.json")
