"""File output and input: every file appears complete or not at all, and JSON carries its checksum.

- `atomic_path` writes under a temporary name in the target's folder and renames into place;
  the temporary name records the host and process that write it, so the leftovers of a process that
  was killed (kill -9, power loss) are removed by the next write of the same file on that host.
- `check_writable` says, before any work is done, that an output path cannot be written (one line).
- `write_json_atomic` adds CHECKSUM_KEY, the sha256 of the canonical JSON of everything else, to a
  JSON object; `read_json` recomputes it and refuses a file that does not match (alter.integrity).
"""

import contextlib
import json
import os
import re
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from alter.errors import AlterError
from alter.integrity import json_sha256

CHECKSUM_KEY = "content_sha256"
_UMASK = os.umask(0)
os.umask(_UMASK)
_HOST = re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname()) or "host"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, owned by another user
        return True
    return True


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Delete the temporary files of `path` left by dead processes of this host; returns them."""
    final = Path(path)
    pattern = re.compile(rf"^\.{re.escape(final.name)}\.{re.escape(_HOST)}-(\d+)\.")
    removed = []
    try:
        siblings = list(final.parent.iterdir())
    except OSError:
        return removed
    for sibling in siblings:
        match = pattern.match(sibling.name)
        if match and int(match.group(1)) != os.getpid() and not _pid_alive(int(match.group(1))):
            with contextlib.suppress(OSError):
                sibling.unlink()
                removed.append(sibling)
    return removed


def _cannot_write(path: Path, error: OSError) -> AlterError:
    reason = error.strerror or error.__class__.__name__
    where = f" ({error.filename})" if error.filename and str(error.filename) != str(path) else ""
    return AlterError(
        f"{path}: cannot write it: {reason}{where}; choose another output path or make its folder writable"
    )


def check_writable(path: str | os.PathLike) -> None:
    """AlterError (one line, naming the path) unless `path` can be written; creates nothing.

    A file is written by a rename in its folder, a folder's files inside it: the folder that would
    take the new file (`path` itself when it is a folder, else the nearest existing one above it) must
    accept one, which is tried for real, so read-only file systems count, even for root.
    """
    target = Path(path)
    folder = target if target.is_dir() else target.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise AlterError(
            f"{target}: cannot write it: {folder} is a file, not a folder; choose another output path"
        )
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".alter-write-check.")
    except OSError as error:
        raise AlterError(
            f"{target}: cannot write it: {error.strerror or error.__class__.__name__} in {folder}; "
            "choose another output path or make that folder writable"
        ) from None
    os.close(fd)
    os.unlink(probe)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path in the same folder as `path`; rename it into place on success.

    The temporary name keeps the final suffix (h5py, imageio and friends pick formats by it).
    On an exception the temporary file is removed and `path` is left untouched. A folder that
    cannot be created or written is an AlterError naming `path`.
    """
    final = Path(path)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(final)
        fd, tmp_name = tempfile.mkstemp(
            dir=final.parent,
            prefix=f".{final.name}.{_HOST}-{os.getpid()}.",
            suffix=suffix if suffix is not None else final.suffix,
        )
    except OSError as error:
        raise _cannot_write(final, error) from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if tmp.exists():  # mkstemp makes 0600 files: give the final file the usual permissions
            os.chmod(tmp, 0o666 & ~_UMASK)
        try:
            os.replace(tmp, final)
        except OSError as error:
            raise _cannot_write(final, error) from None
    finally:
        tmp.unlink(missing_ok=True)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def with_checksum(data: Any) -> Any:
    """`data` with CHECKSUM_KEY set to the sha256 of its canonical JSON (objects only; others unchanged)."""
    if not isinstance(data, dict):
        return data
    content = {k: v for k, v in data.items() if k != CHECKSUM_KEY}
    # the digest of what a reader will parse: JSON turns tuples into lists and keys into strings
    return {**content, CHECKSUM_KEY: json_sha256(json.loads(json.dumps(content)))}


def write_json_atomic(path: str | os.PathLike, data: Any) -> None:
    """JSON (indented, sorted keys), with CHECKSUM_KEY added to an object; atomic."""
    write_text_atomic(path, json.dumps(with_checksum(data), indent=2, sort_keys=True) + "\n")


def read_json(path: str | os.PathLike, fix: str = "rerun the stage that wrote it") -> dict[str, Any]:
    """A JSON object written by write_json_atomic, its checksum verified (CHECKSUM_KEY removed).

    AlterError naming the file and `fix` when it is missing, unreadable, not JSON, not an object,
    without a checksum or with one that does not match its content."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise AlterError(f"{path}: file not found; {fix}") from None
    except UnicodeDecodeError as error:
        raise AlterError(f"{path}: not UTF-8 text (byte {error.start}): the file is damaged; {fix}") from None
    except OSError as error:
        raise AlterError(f"{path}: cannot read it ({error.strerror}); {fix}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise AlterError(
            f"{path}: not valid JSON ({error.msg} at line {error.lineno}): the file is damaged; {fix}"
        ) from None
    except RecursionError:
        raise AlterError(f"{path}: not valid JSON (nested too deeply): the file is damaged; {fix}") from None
    if not isinstance(data, dict):
        raise AlterError(f"{path}: holds a JSON {type(data).__name__}, not an object; {fix}")
    stored = data.pop(CHECKSUM_KEY, None)
    if stored is None:
        raise AlterError(f"{path}: no {CHECKSUM_KEY} (written by an older alter, or edited by hand); {fix}")
    if stored != json_sha256(data):
        raise AlterError(f"{path}: content does not match its {CHECKSUM_KEY}: the file is damaged; {fix}")
    return data
