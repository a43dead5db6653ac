"""Atomic file writing and the no-overwrite rule.

Every file the workbench writes goes through here: written to a temporary file in the
same directory, flushed, then renamed over the target (atomic on POSIX), so a crash
never leaves half a report or half a record behind.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from .errors import ExistsError, WorkbenchError

__all__ = ["atomic_write_bytes", "atomic_write_text", "atomic_write_json", "atomic_write_all", "check_writable",
           "check_outputs", "json_bytes", "to_jsonable"]


def check_writable(path: str | Path, *, force: bool) -> Path:
    """Refuse to replace an existing ``path`` unless ``force``, or a path that cannot be a
    file (a directory, or under something that is not a directory); return it as a Path.

    Called before any long computation, so a bad output path fails at once.
    """
    p = Path(path)
    if p.is_dir():
        raise WorkbenchError("is a directory, not a file", path=p)
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise WorkbenchError(f"cannot write under '{parent}': it is not a directory", path=p)
            break
    if p.exists() and not force:
        raise ExistsError("exists; pass --force to overwrite it", path=p)
    return p


def check_outputs(outputs, *, force: bool, protected=()) -> list[Path]:
    """Check every output of a command before any work: :func:`check_writable` for each, no two
    naming the same file, and none that is one of the ``protected`` paths (the command's inputs
    and their sidecars: ``identify REC.csv --json REC.json`` would put a result where the
    record's metadata belongs, and the next read of the record would fail).

    ``outputs`` is a sequence of ``(label, path)``; a ``None`` path (option not given) is skipped.
    """
    seen: dict[Path, str] = {}
    guarded = {Path(q).resolve(): Path(q) for q in protected}
    checked = []
    for label, path in outputs:
        if path is None:
            continue
        p = Path(path)
        r = p.resolve()
        if r in guarded:
            raise WorkbenchError(f"{label} would overwrite the input '{guarded[r]}'; choose another file", path=p)
        if r in seen:
            raise WorkbenchError(f"{label} and {seen[r]} name the same file", path=p)
        seen[r] = label
        checked.append(check_writable(p, force=force))
    return checked


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file + rename), creating parent dirs."""
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    except OSError as exc:  # read-only place, a file where a directory should be...
        raise WorkbenchError(f"cannot write here ({exc.strerror or type(exc).__name__})", path=p) from None
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file normal permissions
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except OSError as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise WorkbenchError(f"cannot write here ({exc.strerror or type(exc).__name__})", path=p) from None
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p


def atomic_write_all(items) -> list[Path]:
    """Write several files as one: all of them or none.

    ``items`` is a sequence of ``(path, bytes)``. Every file is first written in full to a
    temporary file beside its target; only when all are staged are they renamed into place,
    so a failure while writing (a full disk, a read-only directory) leaves no output at all.
    The renames themselves are atomic each; they cannot fail for want of space.
    """
    staged: list[tuple[str, Path]] = []
    try:
        for path, data in items:
            p = Path(path)
            try:
                p.parent.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
            except OSError as exc:
                raise WorkbenchError(f"cannot write here ({exc.strerror or type(exc).__name__})", path=p) from None
            staged.append((tmp, p))
            try:
                os.chmod(tmp, 0o666 & ~_umask())
                with os.fdopen(fd, "wb") as fh:
                    fh.write(data)
                    fh.flush()
                    os.fsync(fh.fileno())
            except OSError as exc:
                raise WorkbenchError(f"cannot write here ({exc.strerror or type(exc).__name__})", path=p) from None
        for tmp, p in staged:
            os.replace(tmp, p)
    except BaseException:
        for tmp, _ in staged:
            if os.path.exists(tmp):
                os.unlink(tmp)
        raise
    return [p for _, p in staged]


def json_bytes(obj: Any) -> bytes:
    """``obj`` as the indented, numpy-aware JSON :func:`atomic_write_json` writes."""
    return (json.dumps(to_jsonable(obj), indent=2, sort_keys=False) + "\n").encode("utf-8")


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays, complex numbers and dataclasses to JSON types."""
    import dataclasses

    import numpy as np

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        if f != f or f in (float("inf"), float("-inf")):
            return None  # JSON has no NaN/inf; null says "not available"
        return f
    if isinstance(obj, (complex, np.complexfloating)):
        return {"re": to_jsonable(obj.real), "im": to_jsonable(obj.imag)}
    if isinstance(obj, Path):
        return str(obj)
    return obj


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON (numpy-aware) atomically."""
    return atomic_write_bytes(path, json_bytes(obj))
