"""Checked files: ``.npz`` files that say which job wrote them, where they belong and
whether their arrays are intact.

The chunk files of a Monte Carlo study (``chunks/chunk_NNNNN.npz``) and the state of a
tuning run (``state.npz``, ``state.prev.npz``) are written with ``save_checked`` and read
back with ``read_checked``. Besides its arrays, such a file holds one more entry,
``__integrity__``: a ``uint8`` array of UTF-8 JSON, the file's record::

    {"format": 1, "kind": "chunk", "study": "<sha256 of the job's spec>",
     "index": 3, "arrays": ["index", "x0", ...], "sha256": "<checksum of the arrays>"}

* ``study``: ``study_id(spec)``, the SHA-256 of the job's spec (the dict stored as
  ``study.json`` / ``tune.json``) as compact JSON with sorted keys;
* ``index``: where the file belongs (a chunk's number; for a tuning state, its step);
* ``sha256``: ``checksum(arrays)``, over every array's name, dtype, shape and bytes, in the
  order of the sorted names.

``read_checked`` refuses, with an ``IntegrityError`` naming the file and the reason, a
file that cannot be read (empty, truncated, not an ``.npz``, a zip CRC error), that has
no record, that belongs to another job or another index, or whose arrays do not match
their checksum. Files are written atomically, with an ``fsync``
(``outputs.atomic_write_bytes``).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = [
    "IntegrityError",
    "Checked",
    "RECORD",
    "study_id",
    "checksum",
    "save_checked",
    "read_checked",
    "copy_checked",
]

RECORD = "__integrity__"
"""Name of the record entry inside a checked ``.npz``."""

FORMAT = 1


class IntegrityError(ValueError):
    """A checked file that cannot be used; ``str()`` is ``"<file name>: <reason>"``."""

    def __init__(self, path: str | os.PathLike, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path.name}: {reason}")


class Checked(NamedTuple):
    """A verified file: its arrays (the record left out) and its index."""

    arrays: dict
    index: int


def study_id(spec: dict) -> str:
    """SHA-256 (hex) of a job's spec: compact JSON, keys sorted."""
    text = json.dumps(spec, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def checksum(arrays: dict) -> str:
    """SHA-256 (hex) over the arrays in the order of their sorted names: for each, its
    name, dtype (``dtype.str``, byte order included), shape and C-order bytes."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        if a.dtype.hasobject:
            raise ValueError(f"array {name!r} has dtype object, which cannot be checksummed")
        head = json.dumps([name, a.dtype.str, list(a.shape)]).encode("utf-8")
        digest.update(len(head).to_bytes(8, "little") + head)
        data = np.ascontiguousarray(a).tobytes()
        digest.update(len(data).to_bytes(8, "little") + data)
    return digest.hexdigest()


def save_checked(
    path: str | os.PathLike, arrays: dict, *, study: str, index: int, kind: str
) -> None:
    """Write ``arrays`` and their record (``study``, ``index``, ``kind``, checksum) to the
    ``.npz`` ``path`` (compressed), atomically and durably
    (``outputs.atomic_write_bytes``)."""
    from heli_jax.outputs import atomic_write_bytes

    if RECORD in arrays:
        raise ValueError(f"{RECORD!r} is reserved for the record of a checked file")
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    record = {
        "format": FORMAT,
        "kind": kind,
        "study": study,
        "index": int(index),
        "arrays": sorted(arrays),
        "sha256": checksum(arrays),
    }
    blob = np.frombuffer(json.dumps(record, sort_keys=True).encode("utf-8"), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays, **{RECORD: blob})
    atomic_write_bytes(path, buffer.getvalue())


def _parse(path: Path, raw: bytes, study: str, index: int | None, kind: str, owner: str):
    if not raw:
        raise IntegrityError(path, "empty")
    if not raw.startswith(b"PK\x03\x04"):
        raise IntegrityError(path, "not an .npz archive (corrupt)")
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as err:  # BadZipFile, EOFError, zlib.error, CRC, pickle refusal, ...
        raise IntegrityError(
            path, f"unreadable, truncated or corrupt ({type(err).__name__}: {err})"
        ) from None
    blob = arrays.pop(RECORD, None)
    try:
        record = json.loads(bytes(np.asarray(blob, dtype=np.uint8)).decode("utf-8"))
        if not isinstance(record, dict):
            raise ValueError
    except (TypeError, ValueError):
        reason = "no integrity record" if blob is None else "unreadable integrity record"
        raise IntegrityError(path, reason) from None
    if record.get("format") != FORMAT:
        raise IntegrityError(path, f"unknown format {record.get('format')!r}")
    if record.get("kind") != kind:
        raise IntegrityError(path, f"is a {record.get('kind')!r} file, not a {kind!r} file")
    if record.get("study") != study:
        raise IntegrityError(path, f"from another {owner}")
    got = record.get("index")
    if not isinstance(got, int) or isinstance(got, bool):
        raise IntegrityError(path, "unreadable integrity record (no index)")
    if index is not None and got != index:
        raise IntegrityError(path, f"is {kind} {got}, not {kind} {index}")
    if record.get("arrays") != sorted(arrays):
        raise IntegrityError(path, "arrays missing or added (checksum mismatch)")
    try:
        actual = checksum(arrays)
    except ValueError as err:
        raise IntegrityError(path, str(err)) from None
    if record.get("sha256") != actual:
        raise IntegrityError(path, "checksum mismatch (corrupt)")
    return Checked(arrays, got)


def read_checked(
    path: str | os.PathLike,
    *,
    study: str,
    kind: str,
    index: int | None = None,
    owner: str = "study",
) -> Checked:
    """Read and verify a file written by ``save_checked``.

    Args:
      study: the expected ``study_id``.
      kind: the expected kind (``"chunk"``, ``"tuning state"``).
      index: the expected index; ``None`` accepts any (returned in ``Checked.index``).
      owner: the job's name in the message of a file of another job (``"from another
        study"``).

    Raises:
      IntegrityError: the file is missing, unreadable, truncated, of another kind, job or
        index, or its arrays do not match their checksum.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise IntegrityError(path, "missing") from None
    except OSError as err:
        raise IntegrityError(path, f"unreadable ({err.strerror or err})") from None
    return _parse(path, raw, study, index, kind, owner)


def copy_checked(src: str | os.PathLike, dst: str | os.PathLike, *, study: str, kind: str) -> bool:
    """Copy ``src`` to ``dst`` (atomically, durably) if ``src`` verifies (any index).

    Returns:
      Whether it was copied (False: ``src`` missing or bad, ``dst`` left as it was).
    """
    from heli_jax.outputs import atomic_write_bytes

    src = Path(src)
    try:
        raw = src.read_bytes()
        _parse(src, raw, study, None, kind, "job")
    except (OSError, IntegrityError):
        return False
    atomic_write_bytes(dst, raw)
    return True


def read_or_previous(path: Path, read):
    """``read(path)`` of a checkpoint (``state.npz``), or when it does not verify
    ``read(state.prev.npz)``, the one kept before it (``copy_checked``).

    Returns:
      ``(value, None)``, or ``(value, err)`` with the ``IntegrityError`` of ``path`` when
      the previous one was read instead.

    Raises:
      ValueError: neither verifies, naming both reasons and what to do.
    """
    prev = Path(path).with_name("state.prev.npz")
    try:
        return read(path), None
    except IntegrityError as err:
        try:
            return read(prev), err
        except IntegrityError as err_prev:
            raise ValueError(
                f"cannot resume from {str(Path(path).parent)!r}: {err} and {err_prev}; delete "
                f"{Path(path).name} and {prev.name} and start again without --resume "
                "(resume=False), or use a new folder"
            ) from None
