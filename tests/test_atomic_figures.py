"""Figures are written atomically, like every other output: a figure interrupted while it is
written (a kill, Ctrl-C, a full disk) leaves the previous file byte-identical, and no torn
or temporary file."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

from heli_jax.plotting import save_figure  # noqa: E402


def _figure():
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    return fig


def test_a_figure_is_written_whole(tmp_path):
    save_figure(_figure(), tmp_path / "f.png")
    save_figure(_figure(), tmp_path / "f.pdf")
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "f.pdf").read_bytes()[:5] == b"%PDF-"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.pdf", "f.png"]


def test_an_interrupted_figure_leaves_the_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "bands.png"
    path.write_bytes(b"previous figure")
    fig = _figure()

    def torn(target, **kwargs):  # writes part of the figure, then is interrupted
        if hasattr(target, "write"):
            target.write(b"\x89PNG partial")
        else:
            with open(target, "wb") as f:
                f.write(b"\x89PNG partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(fig, "savefig", torn)
    with pytest.raises(KeyboardInterrupt):
        save_figure(fig, path)
    assert path.read_bytes() == b"previous figure"
    assert [p.name for p in tmp_path.iterdir()] == ["bands.png"]
