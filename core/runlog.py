"""Run outputs that survive a crash: atomic file writes and a line-by-line event log.

Every file a run writes is either replaced atomically (written to a temporary file in the same
folder, flushed, then renamed over the target: a reader sees the old or the new file, never half
of one) or appended one JSON line at a time and flushed (a process killed with SIGKILL leaves
every line it finished; the kernel keeps flushed data even when the process dies).
"""

from __future__ import annotations

import functools
import gzip
import json
import math
import os
import subprocess
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """The code a run was made with: a git commit, or the package version.

    The commit is the one of the checkout the package was imported from (``+dirty`` with
    uncommitted changes to tracked files); outside a checkout, ``adaptarm.__version__``. Runs
    recorded over several sessions (``benchmarks/archive.py``) keep it per episode.
    """
    from adaptarm import __version__

    here = str(Path(__file__).resolve().parent)

    def git(*args: str) -> str:
        done = subprocess.run(
            ["git", "-C", here, *args], capture_output=True, text=True, timeout=10, check=True
        )
        return done.stdout.strip()

    try:
        head = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return __version__
    return f"{head}+dirty" if dirty else head


def _finite(value: Any) -> Any:
    """JSON-safe copy: NaN and ±Inf become None (JSON has no such numbers)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return _finite(value.tolist())
    return value


def to_json(value: Any, *, indent: int | None = None) -> str:
    """Serialise to strict JSON (no NaN/Inf literals; numpy values converted)."""
    return json.dumps(_finite(value), indent=indent, allow_nan=False, ensure_ascii=False)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (temporary file + fsync + rename).

    Returns:
        The path written.
    """
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file + fsync + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_json(path: str | Path, value: Any) -> Path:
    """Write ``value`` as indented strict JSON, atomically."""
    return atomic_write_text(path, to_json(value, indent=2) + "\n")


class EventLog:
    """An append-only JSON-lines log, flushed after every line.

    Args:
        path: The ``events.jsonl`` file; opened for appending (a resumed run continues it).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] | None = open(self.path, "a", encoding="utf-8")  # noqa: SIM115
        self.count = 0

    def write(self, event: Mapping[str, Any]) -> None:
        """Append one event (a mapping with at least ``"event"``) as one line, then flush."""
        if self._file is None:
            raise ValueError(f"event log {self.path} is closed")
        self._file.write(to_json(event) + "\n")
        self._file.flush()
        self.count += 1

    def close(self) -> None:
        """Close the file (further writes raise)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> EventLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_events(path: str | Path) -> list[dict[str, Any]]:
    """Read an ``events.jsonl`` file; a torn last line (the writer was killed) is skipped.

    A path ending in ``.gz`` (an archived run: ``benchmarks/archive.py``) is read gzipped.
    """
    events = []
    opener = gzip.open if str(path).endswith(".gz") else open
    with opener(path, "rt", encoding="utf-8") as handle:
        for line in handle:
            try:
                events.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return events


def truncate_after(
    path: str | Path,
    keep: Callable[[dict[str, Any]], bool],
    *,
    keep_prefix_only: bool = False,
) -> int:
    """Cut a JSON-lines file after its last complete line (or its last line that ``keep`` likes).

    A writer killed with SIGKILL may leave a torn last line; appending after it would glue the
    next line onto it. With ``keep_prefix_only`` the file ends after the last valid line for
    which ``keep(line)`` is true (nothing is left if there is none).

    Args:
        path: The file.
        keep: Which lines may end the file.
        keep_prefix_only: Cut after the last line ``keep`` accepts, not after the last valid one.

    Returns:
        The new size of the file [bytes].
    """
    path = Path(path)
    end = 0
    offset = 0
    with open(path, "rb") as handle:
        for raw in handle:
            offset += len(raw)
            if not raw.endswith(b"\n"):
                break  # torn: the writer died in the middle of this line
            try:
                event = json.loads(raw)
            except ValueError:
                break
            if not keep_prefix_only or (isinstance(event, dict) and keep(event)):
                end = offset
    if end != path.stat().st_size:
        os.truncate(path, end)
    return end
