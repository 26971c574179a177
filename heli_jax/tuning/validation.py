"""Held-out validation of gain sets: the one pipeline of ``tuning/validate.py`` and
``tuning/validate_hardware.py``.

``validate`` runs every gain set on the same fresh Monte Carlo scenarios (one resumable
study folder per set, each in its own configuration's loop and uncertainty), summarises
each under one cost (``report.validation_statistics``), evaluates a list of pass/fail
targets over those statistics, writes ``validation.md``, ``validation.json`` and
``metadata.json``, prints one ``PASS``/``FAIL`` line per target and returns the exit
status (0, or 1 if a target is missed).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

from heli_jax.montecarlo import monte_carlo
from heli_jax.outputs import atomic_write_text, claim_output, write_metadata
from heli_jax.rollout import output_bound
from heli_jax.tuning.config import TuneConfig
from heli_jax.tuning.report import validation_statistics

__all__ = ["Check", "GainSet", "Report", "axes", "validate"]


class GainSet(NamedTuple):
    """One gain set of a validation.

    Attributes:
      name: its key in the statistics and the name of its study folder under ``out``.
      label: its column header in ``validation.md``.
      gains: the gains, of ``config.sim.controller``.
      config: the tuning configuration it runs in: its loop (``sim``, with the
        controller) and its scenario distribution (``uncertainty``); its seeds count as
        used in tuning.
      q: the output bound (2,) of its cost (default: that of ``gains``).
    """

    name: str
    label: str
    gains: object
    config: TuneConfig
    q: object = None


class Check(NamedTuple):
    """A pass/fail target: ``name`` is the line printed (``PASS  <name>``) and its key in
    ``validation.json``; ``passes`` maps the statistics (by set name) to whether it holds."""

    name: str
    passes: Callable[[dict[str, dict]], bool]


class Report(NamedTuple):
    """The text of ``validation.md`` around its table and targets.

    Attributes:
      title: the heading.
      intro: paragraphs before the table.
      rows: the table's rows from the statistics (by set name): ``(label, cell, ...)``,
        one cell per set, in the order of the sets.
      footer: lines after the targets.
    """

    title: str
    intro: Sequence[str]
    rows: Callable[[dict[str, dict]], list[tuple[str, ...]]]
    footer: Sequence[str] = ()


def validate(
    sets: Sequence[GainSet],
    checks: Sequence[Check],
    *,
    cost: TuneConfig,
    seed: int,
    runs: int,
    out: Path,
    command: str,
    spec: dict,
    report: Report,
    metadata: dict | None = None,
    progress: bool = True,
    per_set: Callable[[GainSet], dict] | None = None,
    extra_files: Callable[[Path], None] | None = None,
) -> int:
    """Validate ``sets`` on ``runs`` fresh scenarios of ``seed`` against ``checks``.

    Args:
      sets: the gain sets (names unique), in the table's order.
      checks: the targets, in the order printed.
      cost: the configuration whose cost (``weights``, over its ``sim``'s limit and
        horizon) every set's statistics use.
      seed: the scenarios' seed; refused if it is a training or validation seed of
        ``cost`` or of a set's configuration.
      runs: scenarios per set.
      out: the output folder; claimed for ``command`` with ``spec`` (resumable: a second
        call with the same ``spec`` reuses the finished chunks of each study).
      command: the program's name (``validate``, ``validate_hardware``).
      spec: what makes the results (JSON-able): the claim of ``out``.
      report: the text of ``validation.md``.
      metadata: the configuration recorded in ``metadata.json`` (default ``spec``).
      progress: show the studies' progress on stderr.
      per_set: called after each set's study; the entries of the dict it returns are
        added to that set's statistics (before the checks).
      extra_files: called with ``out`` after ``validation.md`` and ``validation.json`` are
        written, to write more results.

    Returns:
      0 if every target is met, else 1.

    Raises:
      ValueError: a used seed, duplicate set names, an ``out`` of another job, a bad
        study argument.
    """
    names = [s.name for s in sets]
    if len(set(names)) != len(names):
        raise ValueError(f"gain set names must be unique, got {names}")
    configs = [cost, *(s.config for s in sets)]
    used = sorted({c.seed for c in configs} | {c.validation_seed for c in configs})
    if seed in used:
        raise ValueError(
            f"--seed={seed} was used in tuning (training and validation seeds "
            f"{', '.join(map(str, used))}); validation needs fresh scenarios"
        )
    out = Path(out)
    claim_output(out, command, spec, resume=True)
    statistics = {}
    for s in sets:
        result = monte_carlo(
            seed,
            runs,
            s.gains,
            s.config.sim,
            s.config.uncertainty,
            out_dir=out / s.name,
            resume=True,
            progress=progress,
        )
        q = output_bound(s.gains) if s.q is None else s.q
        statistics[s.name] = validation_statistics(result.summary, q, cost.sim, cost.weights)
        if per_set is not None:
            statistics[s.name].update(per_set(s))
    passed = {c.name: bool(c.passes(statistics)) for c in checks}
    atomic_write_text(out / "validation.md", _markdown(report, sets, statistics, passed))
    atomic_write_text(
        out / "validation.json",
        json.dumps({"statistics": statistics, "checks": passed}, indent=2) + "\n",
    )
    if extra_files is not None:
        extra_files(out)
    write_metadata(out, spec if metadata is None else metadata, seed=seed)
    for name, ok in passed.items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    return 0 if all(passed.values()) else 1


def _markdown(report: Report, sets, statistics: dict, passed: dict) -> str:
    lines = [f"# {report.title}", ""]
    for paragraph in report.intro:
        lines += [paragraph, ""]
    lines += [
        "| | " + " | ".join(s.label for s in sets) + " |",
        "|---|" + "---|" * len(sets),
        *("| " + " | ".join(row) + " |" for row in report.rows(statistics)),
        "",
        *(f"- {'PASS' if ok else 'FAIL'}: {name}" for name, ok in passed.items()),
    ]
    if report.footer:
        lines += ["", *report.footer]
    return "\n".join(lines) + "\n"


def axes(values, spec: str = ".2f", scale: float = 1.0) -> str:
    """A per-axis statistic as a table cell: ``"pitch / yaw"``, each ``scale * x`` formatted
    with ``spec`` (``axes(rms_z1, ".2f", 1e3)``: mrad)."""
    return " / ".join(f"{scale * x:{spec}}" for x in values)
