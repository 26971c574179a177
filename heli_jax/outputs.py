"""Output folders: atomic writes and the provenance record (``metadata.json``).

Every command that writes results records, beside them, the configuration and
seed that produced them, the versions of the packages involved and the git
revision of the source tree, so that a figure can always be traced back.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import io
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "save_npz",
    "provenance",
    "to_jsonable",
    "write_metadata",
    "claim_folder",
    "check_out_dir",
    "claim_output",
    "MARKER",
]

_PACKAGES = ("heli-jax", "jax", "jaxlib", "numpy", "optax", "matplotlib", "scipy")


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically and durably: a temporary file in the same folder,
    ``fsync``-ed, renamed over ``path``, then the folder ``fsync``-ed where the system allows.
    After a crash (even ``kill -9`` or a power loss), ``path`` is either its old or its new
    file, never a mix."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=_TEMPORARY)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:  # make the rename itself durable (POSIX; not possible on Windows)
        folder = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(folder)
    except OSError:
        pass
    finally:
        os.close(folder)


_TEMPORARY = ".tmp"


def is_temporary(path: Path) -> bool:
    """Whether ``path`` is the temporary file of an ``atomic_write_bytes`` that never
    reached its rename (the process was killed or interrupted while writing): not content
    of its folder."""
    return path.name.startswith(".") and path.name.endswith(_TEMPORARY) and path.is_file()


def _content(folder: Path) -> list[Path]:
    """The entries of ``folder`` but the temporaries of interrupted writes."""
    return [p for p in folder.iterdir() if not is_temporary(p)]


def _remove_temporaries(folder: Path) -> None:
    for p in folder.iterdir():
        if is_temporary(p):
            p.unlink(missing_ok=True)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Atomic text write (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def save_npz(path: str | os.PathLike, **arrays) -> None:
    """Atomically and durably write a compressed ``.npz`` of NumPy-convertible arrays
    (``atomic_write_bytes``: after a crash, ``path`` is either its old or its new file)."""
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **{k: np.asarray(v) for k, v in arrays.items()})
    atomic_write_bytes(path, buffer.getvalue())


def _git_revision() -> str:
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10
        )
        if rev.returncode != 0:
            return "unknown"
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance() -> dict:
    """Package versions, Python, platform, JAX devices and git revision."""
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    import jax

    return {
        "versions": versions,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "jax_backend": jax.default_backend(),
        "jax_device_count": jax.device_count(),
        "git_revision": _git_revision(),
        "command": sys.argv,
    }


def to_jsonable(obj):
    """Config dataclasses, parameter NamedTuples and arrays as plain JSON values; a
    ``Controller``, ``Plant`` or ``Actuator`` as the name it is loaded by
    (``controllers.spec_of``), a ``Reference`` as its name and params, and an object with
    an ``as_record()`` method (a tuning ``Strategy``: its name, options and the functions
    it is made of) as what that method returns."""
    from heli_jax.controllers import spec_of
    from heli_jax.protocols import Actuator, Controller, Plant
    from heli_jax.reference import Reference

    if isinstance(obj, (Controller, Plant, Actuator)):
        return spec_of(obj)
    if callable(getattr(obj, "as_record", None)) and not isinstance(obj, type):
        return to_jsonable(obj.as_record())
    if isinstance(obj, Reference):
        return {"reference": obj.name, "params": to_jsonable(obj.params)}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if hasattr(obj, "_asdict"):
        return {"type": type(obj).__name__, **{k: to_jsonable(v) for k, v in obj._asdict().items()}}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    arr = np.asarray(obj)
    return arr.item() if arr.ndim == 0 else arr.tolist()


def write_metadata(
    out_dir: str | os.PathLike, config: dict, seed: int | None = None, extra: dict | None = None
) -> dict:
    """Write ``metadata.json`` (config, seed, provenance, ``extra``) into ``out_dir``."""
    meta = {"config": to_jsonable(config), "seed": seed, **provenance(), **(extra or {})}
    atomic_write_text(Path(out_dir) / "metadata.json", json.dumps(meta, indent=2) + "\n")
    return meta


CODE_CHANGED = (
    "the code of the simulated loop changed since these results were written (an edited "
    "controller or plant, or another version of heli_jax or JAX: the spec's program "
    "fingerprint, heli_jax.fingerprint)"
)
"""Why ``claim_folder`` refuses a folder whose spec differs from the new one only in its
``"program"`` entry."""


def _fingerprint(spec: dict) -> str:
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def claim_folder(
    out_dir: Path,
    spec_name: str,
    spec: dict,
    resume: bool,
    started: bool,
    what: str,
    *,
    write: bool = True,
) -> None:
    """Make ``out_dir`` the home of the job described by ``spec`` (a JSON-able dict).

    A new or empty folder gets ``spec_name`` written into it. A folder already holding
    ``spec_name`` is accepted only for the same spec (compared by content), and, when
    the job has ``started`` writing results there, only with ``resume``. With ``write``
    False the folder is only checked (a job of several folders checks them all first).

    Raises:
      ValueError: another job's folder, results present without ``resume``, or a
        non-empty folder without ``spec_name``.
    """
    check_out_dir(out_dir)
    spec_file = out_dir / spec_name
    if spec_file.exists():
        try:
            held = json.loads(spec_file.read_text())
        except (OSError, ValueError, RecursionError) as err:  # unreadable, not JSON (corrupt)
            raise ValueError(
                f"out_dir={str(out_dir)!r}: {str(spec_file)!r} is corrupt, it cannot be read as "
                f"JSON ({err}); use a new folder"
            ) from None
        if _fingerprint(held) != _fingerprint(spec):
            same_but_code = isinstance(held, dict) and "program" in spec
            same_but_code = same_but_code and held.get("program") != spec["program"]
            same_but_code = same_but_code and _fingerprint(
                {k: v for k, v in held.items() if k != "program"}
            ) == _fingerprint({k: v for k, v in spec.items() if k != "program"})
            if same_but_code:
                raise ValueError(
                    f"out_dir={str(out_dir)!r}: {CODE_CHANGED}; its results are kept as they "
                    "are, use a new folder"
                )
            raise ValueError(
                f"out_dir={str(out_dir)!r} holds another {what}'s results (different "
                "configuration, seed or size); use a new folder"
            )
        if not resume and started:
            raise ValueError(
                f"out_dir={str(out_dir)!r} already holds results of this {what}; "
                "pass resume=True (--resume) to continue it, or use a new folder"
            )
    elif out_dir.exists() and any(p.name != MARKER for p in _content(out_dir)):
        raise ValueError(f"out_dir={str(out_dir)!r} is not empty and holds no {spec_name}")
    if not write:
        return
    out_dir.mkdir(parents=True, exist_ok=True)
    _remove_temporaries(out_dir)  # of a write this job's last process did not finish
    atomic_write_text(spec_file, json.dumps(spec, indent=2, sort_keys=True) + "\n")


MARKER = ".heli_jax"
"""The file by which ``claim_output`` marks a command's output folder: JSON with the
command and the configuration that made it."""


def check_out_dir(out_dir: str | os.PathLike) -> Path:
    """Check, creating nothing, that ``out_dir`` is a folder or can be created as one, and
    that it can be written.

    Raises:
      ValueError: naming the path: ``out_dir`` is an existing file, lies under a file, or
        its nearest existing folder is not writable.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir={str(out)!r} is an existing file, not a folder")
    existing = out
    while not os.path.lexists(existing) and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(
            f"out_dir={str(out)!r} lies under {str(existing)!r}, which is not a folder"
        )
    if not os.access(existing, os.W_OK | os.X_OK):
        where = "" if existing == out else f": {str(existing)!r} is not writable"
        raise ValueError(f"out_dir={str(out)!r} cannot be written (permission denied{where})")
    return out


def claim_output(
    out_dir: str | os.PathLike,
    command: str,
    config: dict,
    *,
    resume: bool = False,
    what: str | None = None,
) -> Path:
    """Make ``out_dir`` the output folder of ``heli-jax <command>`` run with ``config``.

    The one claim of a command's top-level folder: the folder is checked
    (``check_out_dir``), then a new or empty folder gets ``MARKER`` (``.heli_jax``)
    recording ``command`` and ``config`` (JSON-able, e.g. ``SimConfig`` and gains). A folder
    is refused when it was made by another command, by the same command with another
    configuration, or when it is not empty and holds no marker (results of something
    else). A folder of the same command and configuration is accepted: ``simulate`` and
    ``paper`` rewrite their (identical) results, and the resumable commands check their
    own state (``claim_folder`` with ``resume``) below it.

    Args:
      resume: the command's ``--resume`` (recorded nowhere; passed to ``claim_folder``).
      what: the name of a run in the messages (default ``"heli-jax <command> run"``).

    Returns:
      ``Path(out_dir)``, which exists afterwards.

    Raises:
      ValueError: as above, naming the folder.
    """
    out = check_out_dir(out_dir)
    what = f"heli-jax {command} run" if what is None else what
    marker = out / MARKER
    if marker.is_file():
        try:
            held = json.loads(marker.read_text()).get("command")
        except (OSError, ValueError, RecursionError, AttributeError):
            held = command  # corrupt: claim_folder says so
        if held != command:
            raise ValueError(
                f"out_dir={str(out)!r} holds the results of heli-jax {held}, not of heli-jax "
                f"{command}; use a new folder"
            )
    elif out.exists() and _content(out):
        raise ValueError(
            f"out_dir={str(out)!r} is not empty and was not made by heli-jax {command} (it "
            f"holds no {MARKER} file); use a new or an empty folder"
        )
    spec = {"command": command, "config": to_jsonable(config)}
    claim_folder(out, MARKER, spec, resume, False, what)
    return out
