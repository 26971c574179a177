"""Chunked jobs: a job of independent chunks, each a dict of NumPy arrays, computed one
after another and, with an output folder, each written as it finishes so that an
interrupted job resumes losing at most one chunk.

The folder of a job::

    <spec_name>               the job's spec (JSON, ``outputs.claim_folder``)
    chunks/chunk_NNNNN.npz    one checked file per finished chunk (``heli_jax.integrity``)

A chunk found in the folder is used only when it verifies (readable, of this job's spec,
of its index, arrays matching their checksum); a bad one is named on stderr and
recomputed. With several processes (``jax.distributed``) sharing the folder, process p
computes the chunks c with ``c % process_count == p`` (it uses any chunk already written,
whoever wrote it), and the process that finds every chunk written returns them all.
The Monte Carlo studies (``heli_jax.montecarlo``) are such jobs.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import jax

from heli_jax.integrity import IntegrityError, read_checked, save_checked, study_id
from heli_jax.outputs import claim_folder
from heli_jax.progress import Progress, note

__all__ = ["ChunkedJob", "Chunks", "run_chunked"]


class ChunkedJob(NamedTuple):
    """How a kind of chunked job is named in its folder and on stderr."""

    label: str
    """Prefix of its stderr lines, e.g. ``"[monte carlo]"``."""
    spec_name: str
    """File of its spec in the folder, e.g. ``"study.json"``."""
    what: str
    """The job in ``claim_folder``'s messages, e.g. ``"study"``."""
    unit: str
    """Plural name of the units the chunks count, for the progress (``"runs"``)."""


class Chunks(NamedTuple):
    """Result of ``run_chunked``."""

    parts: list[dict]
    """The chunks' arrays, in chunk order: all of them, or, when not ``complete``, this
    process's only."""
    complete: bool
    """False on a process of a multi-process job whose other chunks are not written yet
    (or bad)."""


def _chunk_path(out: Path, c: int) -> Path:
    return out / "chunks" / f"chunk_{c:05d}.npz"


def _save_chunk(path: Path, part: dict, spec: dict, c: int) -> None:
    """Write chunk ``c`` of the job ``spec`` as a checked file (``heli_jax.integrity``)."""
    save_checked(path, part, study=study_id(spec), index=c, kind="chunk")


def _load_chunk(path: Path, spec: dict, c: int, then: str | None, label: str) -> dict | None:
    """Chunk ``c`` of the job ``spec`` from ``path``, verified (``heli_jax.integrity``:
    readable, of this job, of index ``c``, arrays matching their checksum); ``None`` when
    it is missing, or bad: a bad file is then named on stderr after ``label``, with
    ``then`` (what is done about it; None: nothing is printed)."""
    if not path.exists():
        return None
    try:
        checked = read_checked(path, study=study_id(spec), kind="chunk", index=c)
    except IntegrityError as err:
        if then is not None:
            note(f"{label} {err.path}: {err.reason}; {then}")
        return None
    return checked.arrays


def run_chunked(
    job: ChunkedJob,
    spec: dict,
    out_dir: Path | None,
    sizes: Sequence[int],
    compute: Callable[[int], dict],
    *,
    resume: bool,
    progress: bool,
) -> Chunks:
    """Run the chunks ``0 .. len(sizes) - 1`` of the job ``spec``.

    With ``out_dir`` the folder is claimed first (``claim_folder`` with
    ``job.spec_name``: a folder of another job, or of this one without ``resume`` once a
    chunk is written, is refused), a chunk already there that verifies is loaded instead
    of computed, and each computed chunk is written atomically as it finishes.

    Args:
      job: the kind of job (names in the folder and on stderr).
      spec: the job's spec (JSON-able dict); chunk files carry its hash.
      out_dir: the job's folder, or None (nothing read or written); required when
        ``jax.process_count() > 1`` (the processes share it).
      sizes: (n_chunks,) units of each chunk (``job.unit``), for the progress.
      compute: chunk index -> its dict of NumPy arrays (no IO).
      resume: continue the job held by ``out_dir``.
      progress: one progress update per chunk on stderr (``heli_jax.progress``): loaded
        chunks are counted, not timed; the first computed one (with compilation) is left
        out of the rate.

    Returns:
      ``Chunks``.

    Raises:
      ValueError: an ``out_dir`` that holds another job (``claim_folder``).
    """
    out = out_dir
    if out is not None:
        started = any((out / "chunks").glob("chunk_*.npz"))
        claim_folder(out, job.spec_name, spec, resume, started, job.what)
        (out / "chunks").mkdir(exist_ok=True)
    n_chunks = len(sizes)
    bar = Progress(job.label, sum(sizes), job.unit, enabled=progress)
    process, n_processes = jax.process_index(), jax.process_count()
    parts = []
    for c, size in enumerate(sizes):
        path = None if out is None else _chunk_path(out, c)
        part = None
        if path is not None:
            # a bad chunk of another process is left to it (and named below)
            then = "recomputing" if c % n_processes == process else None
            part = _load_chunk(path, spec, c, then, job.label)
        computed = part is None
        if computed:
            if c % n_processes != process:  # another process's chunk
                continue
            part = compute(c)
            if path is not None:
                _save_chunk(path, part, spec, c)
        parts.append(part)
        bar.update(size, computed, f"chunk {c + 1}/{n_chunks}" + ("" if computed else " from disk"))
        if bar.done >= bar.total:
            bar.close()

    if n_processes > 1:
        then = "its process recomputes it when resumed"
        loaded = [
            _load_chunk(_chunk_path(out, c), spec, c, then, job.label) for c in range(n_chunks)
        ]
        missing = [c for c, part in enumerate(loaded) if part is None]
        if missing:
            print(
                f"{job.label} process {process}: done; {len(missing)} chunk(s) of other "
                "processes not written yet (or bad); rerun with resume=True once they are, "
                "to assemble",
                file=sys.stderr,
                flush=True,
            )
            return Chunks(parts, False)
        parts = loaded
    return Chunks(parts, True)
