"""Checked files (heli_jax.integrity): the chunks of a Monte Carlo study and the state of a
tuning run carry their job's identity, their index and a checksum; on resume a bad file
(unreadable, truncated, empty, of another study, of another index, corrupt) is named on
stderr and recomputed (chunks) or replaced by the previous state (tuning), and the final
results equal those of an uninterrupted run, bitwise."""

import dataclasses
import json
import shutil
import zipfile

import jax
import numpy as np
import pytest

import heli_jax as hj
import heli_jax.montecarlo as mc
from heli_jax import integrity, tuning
from heli_jax.montecarlo import monte_carlo
from heli_jax.objective import CostWeights
from heli_jax.outputs import to_jsonable
from heli_jax.tuning import Parametrisation, Problem, TuneConfig, tune
from heli_jax.tuning.state import load_state

SEED, N_RUNS, CHUNK = 3, 48, 16  # 3 chunks of 16 runs
CFG = hj.SimConfig(t_final=0.05)
OUTPUTS = ("summary.csv", "results.npz", "metadata.json")


def _study(out, seed=SEED, resume=False):
    return monte_carlo(
        seed,
        N_RUNS,
        hj.Gains(),
        CFG,
        chunk_size=CHUNK,
        n_record=8,
        out_dir=out,
        resume=resume,
        progress=False,
    )


def _chunk(folder, c):
    return folder / "chunks" / f"chunk_{c:05d}.npz"


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    """The uncorrupted study, and a study of another seed (the same size)."""
    root = tmp_path_factory.mktemp("integrity")
    _study(root / "clean")
    _study(root / "other_seed", seed=SEED + 1)
    return root / "clean", root / "other_seed"


# Each corruption: (chunk, what is done to it, the reason named on stderr or None when the
# chunk is simply missing, which is recomputed without a message).


def _truncate(path, _clean, _other):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _empty(path, _clean, _other):
    path.write_bytes(b"")


def _from_chunk_0(path, clean, _other):
    shutil.copyfile(_chunk(clean, 0), path)


def _from_other_seed(path, _clean, other):
    shutil.copyfile(other / "chunks" / path.name, path)


def _flip_array_byte(path, _clean, _other):
    """One bit of one array changed, the file rewritten as a valid .npz (zip CRCs match,
    the record kept): only the checksum can see it."""
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    value = arrays["summary.rms_z1"].copy()
    value.view(np.uint8)[5] ^= 0x10
    arrays["summary.rms_z1"] = value
    np.savez_compressed(path, **arrays)


def _flip_file_byte(path, _clean, _other):
    """One byte flipped in the compressed data of the largest array."""
    with zipfile.ZipFile(path) as z:
        info = max(z.infolist(), key=lambda i: i.compress_size)
    raw = bytearray(path.read_bytes())
    name_len = int.from_bytes(raw[info.header_offset + 26 : info.header_offset + 28], "little")
    extra_len = int.from_bytes(raw[info.header_offset + 28 : info.header_offset + 30], "little")
    start = info.header_offset + 30 + name_len + extra_len
    raw[start + info.compress_size // 2] ^= 0xFF
    path.write_bytes(bytes(raw))


def _no_record(path, _clean, _other):
    """A chunk without a record (as written before the files were checked)."""
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if k != integrity.RECORD}
    np.savez_compressed(path, **arrays)


def _delete(path, _clean, _other):
    path.unlink()


CASES = {
    "truncated_and_empty": {
        1: (_truncate, "unreadable, truncated or corrupt"),
        2: (_empty, "empty"),
    },
    "swapped_and_other_seed": {
        1: (_from_chunk_0, "is chunk 0, not chunk 1"),
        2: (_from_other_seed, "from another study"),
    },
    "flipped_bytes": {
        0: (_flip_array_byte, "checksum mismatch"),
        2: (_flip_file_byte, "unreadable, truncated or corrupt"),
    },
    "no_record_and_missing": {
        0: (_no_record, "no integrity record"),
        1: (_delete, None),
    },
}


@pytest.mark.parametrize("case", CASES)
def test_bad_chunks_are_named_and_recomputed(studies, tmp_path, capsys, case):
    """Each bad chunk is named on one stderr line and recomputed, the good ones are
    used as they are, and summary.csv equals the uncorrupted study's, bitwise."""
    clean, other = studies
    folder = tmp_path / "study"
    shutil.copytree(clean, folder)
    for name in OUTPUTS:
        (folder / name).unlink()
    for c, (corrupt, _) in CASES[case].items():
        corrupt(_chunk(folder, c), clean, other)
    kept = {c: _chunk(folder, c).stat().st_mtime_ns for c in range(3) if c not in CASES[case]}
    capsys.readouterr()
    _study(folder, resume=True)
    err = capsys.readouterr().err
    for c, (_, reason) in CASES[case].items():
        lines = [line for line in err.splitlines() if f"chunk_{c:05d}.npz" in line]
        if reason is None:
            assert not lines, err
        else:
            assert len(lines) == 1, err
            assert f"chunk_{c:05d}.npz: {reason}" in lines[0] and "recomputing" in lines[0]
    assert len(err.strip().splitlines()) == sum(r is not None for _, r in CASES[case].values())
    for c, mtime in kept.items():  # not rewritten
        assert _chunk(folder, c).stat().st_mtime_ns == mtime
    assert (folder / "summary.csv").read_bytes() == (clean / "summary.csv").read_bytes()
    spec = json.loads((folder / "study.json").read_text())
    for c in range(3):  # every chunk verifies again, with the uncorrupted arrays
        got = integrity.read_checked(
            _chunk(folder, c), study=integrity.study_id(spec), kind="chunk", index=c
        )
        want = integrity.read_checked(
            _chunk(clean, c), study=integrity.study_id(spec), kind="chunk", index=c
        )
        assert got.arrays.keys() == want.arrays.keys()
        for name in want.arrays:
            np.testing.assert_array_equal(got.arrays[name], want.arrays[name], err_msg=name)


def test_multi_process_assembly_verifies_the_chunks(studies, tmp_path, capsys, monkeypatch):
    """Two processes (jax.process_count patched): process 0 finds the chunk of process 1
    from another study, names it and does not assemble; process 1 recomputes it and
    assembles the study, bitwise the uncorrupted one."""
    clean, other = studies
    folder = tmp_path / "study"
    shutil.copytree(clean, folder)
    for name in OUTPUTS:
        (folder / name).unlink()
    _from_other_seed(_chunk(folder, 1), clean, other)
    monkeypatch.setattr(mc.jax, "process_count", lambda: 2)
    monkeypatch.setattr(mc.jax, "process_index", lambda: 0)
    capsys.readouterr()
    assert not _study(folder, resume=True).complete
    err = capsys.readouterr().err
    assert "chunk_00001.npz: from another study; its process recomputes it" in err
    assert "chunk_00000" not in err and "chunk_00002" not in err
    assert not (folder / "summary.csv").exists()
    monkeypatch.setattr(mc.jax, "process_index", lambda: 1)
    assert _study(folder, resume=True).complete
    err = capsys.readouterr().err
    assert "chunk_00001.npz: from another study; recomputing" in err
    assert (folder / "summary.csv").read_bytes() == (clean / "summary.csv").read_bytes()


def test_checked_file_format(tmp_path):
    """The record: study id, index, kind and a checksum over names, dtypes, shapes and
    bytes; read_checked refuses another kind, study or index, and a changed array."""
    arrays = {"a": np.arange(6, dtype=np.float64).reshape(2, 3), "b": np.array("text")}
    study = integrity.study_id({"seed": 1, "x": [1.5, 2]})
    assert study == integrity.study_id({"x": [1.5, 2], "seed": 1})  # key order ignored
    assert study != integrity.study_id({"seed": 2, "x": [1.5, 2]})
    path = tmp_path / "f.npz"
    integrity.save_checked(path, arrays, study=study, index=7, kind="chunk")
    got = integrity.read_checked(path, study=study, kind="chunk", index=7)
    assert got.index == 7 and sorted(got.arrays) == ["a", "b"]
    with np.load(path) as data:
        record = json.loads(bytes(data[integrity.RECORD]).decode())
    assert record == {
        "format": 1,
        "kind": "chunk",
        "study": study,
        "index": 7,
        "arrays": ["a", "b"],
        "sha256": integrity.checksum(arrays),
    }
    # the checksum sees the dtype and the shape, not only the bytes
    assert integrity.checksum(arrays) != integrity.checksum(arrays | {"a": arrays["a"].T})
    assert integrity.checksum(arrays) != integrity.checksum(
        arrays | {"a": arrays["a"].view(np.int64)}
    )
    refusals = [
        (dict(study=study, kind="tuning state", index=7), "is a 'chunk' file"),
        (dict(study="0" * 64, kind="chunk", index=7, owner="job"), "from another job"),
        (dict(study=study, kind="chunk", index=8), "is chunk 7, not chunk 8"),
    ]
    for kwargs, reason in refusals:
        with pytest.raises(integrity.IntegrityError, match=f"^f.npz: {reason}"):
            integrity.read_checked(path, **kwargs)
    with pytest.raises(integrity.IntegrityError, match="^missing.npz: missing"):
        integrity.read_checked(tmp_path / "missing.npz", study=study, kind="chunk")
    (tmp_path / "text.npz").write_text("not an archive")
    with pytest.raises(integrity.IntegrityError, match="not an .npz archive"):
        integrity.read_checked(tmp_path / "text.npz", study=study, kind="chunk")
    with pytest.raises(ValueError, match="reserved"):
        integrity.save_checked(
            path, {integrity.RECORD: np.zeros(1)}, study=study, index=0, kind="chunk"
        )
    assert not integrity.copy_checked(
        tmp_path / "text.npz", tmp_path / "c.npz", study=study, kind="chunk"
    )
    assert not (tmp_path / "c.npz").exists()
    assert integrity.copy_checked(path, tmp_path / "c.npz", study=study, kind="chunk")
    assert (tmp_path / "c.npz").read_bytes() == path.read_bytes()


# Tuning: state.npz (and state.prev.npz, the state one step before).

TUNE = TuneConfig(
    sim=CFG,
    parametrisation=Parametrisation(("k", "K2", "b1")),
    weights=CostWeights(aggregate="mean"),
    per_run_clip=None,
    n_train=2,
    n_validation=2,
    steps=3,
    validate_every=2,
)


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """An uninterrupted tuning run, the same run interrupted in its third step (its
    folder holds state.npz before step 2 and state.prev.npz before step 1)."""
    root = tmp_path_factory.mktemp("integrity_tune")
    tune(TUNE, root / "full", progress=False)
    real = tuning.Objective.value_and_grad
    calls = {"n": 0}

    def failing(self, *args):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self, *args)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(tuning.Objective, "value_and_grad", failing)
        with pytest.raises(KeyboardInterrupt):
            tune(TUNE, root / "cut", progress=False)
    return root / "full", root / "cut"


def _state_step(path):
    with np.load(path) as data:
        return int(data["next_step"])


def _other_config_state(path, folder):
    """``path``'s arrays in a state file of another configuration (seed 9): the record a
    run of that configuration writes (tests/test_crash.py copies a real one)."""
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if k != integrity.RECORD}
    other = integrity.study_id(to_jsonable(dataclasses.replace(TUNE, seed=9)))
    step = int(arrays["next_step"])
    integrity.save_checked(
        folder / "state.npz", arrays, study=other, index=step, kind="tuning state"
    )


def _assert_same_results(folder, full):
    assert (folder / "gains.json").read_bytes() == (full / "gains.json").read_bytes()
    assert (folder / "final_gains.json").read_bytes() == (full / "final_gains.json").read_bytes()

    def numbers(path):
        lines = path.read_text().splitlines()
        header = lines[0].split(",")
        wall = header.index("wall_s")
        return [[v for i, v in enumerate(line.split(",")) if i != wall] for line in lines]

    assert numbers(folder / "history.csv") == numbers(full / "history.csv")


def test_tuning_state_is_checked_and_the_previous_one_kept(tuned):
    _, cut = tuned
    assert _state_step(cut / "state.npz") == 2 and _state_step(cut / "state.prev.npz") == 1
    spec = json.loads((cut / "tune.json").read_text())  # the config and its program
    checked = integrity.read_checked(
        cut / "state.npz",
        study=integrity.study_id(spec),
        kind="tuning state",
        owner="tuning run",
    )
    assert checked.index == 2


@pytest.mark.parametrize("case", ["truncated", "empty", "another_config", "no_state", "array_byte"])
def test_bad_state_is_named_and_the_previous_state_used(tuned, tmp_path, capsys, case):
    """A bad state.npz is named on stderr; the run resumes from state.prev.npz (one step
    back) and ends with the gains.json, final_gains.json and history numbers of the
    uninterrupted run, bitwise."""
    full, cut = tuned
    folder = tmp_path / "cut"
    shutil.copytree(cut, folder)
    state = folder / "state.npz"
    reason = {
        "truncated": "unreadable, truncated or corrupt",
        "empty": "empty",
        "another_config": "from another tuning run",
        "no_state": "missing",
        "array_byte": "checksum mismatch",
    }[case]
    if case == "truncated":
        state.write_bytes(state.read_bytes()[:-100])
    elif case == "empty":
        state.write_bytes(b"")
    elif case == "another_config":
        _other_config_state(cut / "state.npz", folder)
    elif case == "no_state":
        state.unlink()
    else:
        with np.load(state) as data:
            arrays = {k: data[k] for k in data.files}
        theta = arrays["best_theta"].copy()
        theta[0] = np.nextafter(theta[0], np.inf)  # the last bit of one parameter
        arrays["best_theta"] = theta
        np.savez_compressed(state, **arrays)
    capsys.readouterr()
    if case in ("truncated", "another_config"):
        tune(TUNE, folder, resume=True, progress=False)
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err
        assert f"state.npz: {reason}" in err[0]
        assert "; resuming from state.prev.npz (before step 1)" in err[0]
        _assert_same_results(folder, full)
    else:
        problem = Problem(TUNE)
        template = TUNE.strategy().init(problem, problem.x0, jax.random.key(0))
        loaded = load_state(state, template, json.loads((folder / "tune.json").read_text()))
        assert loaded.next_step == 1  # the step of state.prev.npz
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"state.npz: {reason}" in err[0]
        assert "; resuming from state.prev.npz (before step 1)" in err[0]


def test_no_good_state_is_refused_by_name(tuned, tmp_path):
    """Both state files bad: resume is refused, naming both and what to do."""
    _, cut = tuned
    folder = tmp_path / "cut"
    shutil.copytree(cut, folder)
    (folder / "state.npz").write_bytes(b"")
    prev = folder / "state.prev.npz"
    prev.write_bytes(prev.read_bytes()[:50])
    with pytest.raises(ValueError) as err:
        tune(TUNE, folder, resume=True, progress=False)
    message = str(err.value)
    assert "state.npz: empty" in message
    assert "state.prev.npz: unreadable, truncated or corrupt" in message
    assert "without --resume" in message
