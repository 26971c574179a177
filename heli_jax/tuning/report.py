"""The report of a finished tuning run: ``tuning_report`` draws its figures (objective
history, gain trajectories, validation bands with the initial and the tuned gains)
and writes ``tuning.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from heli_jax.objective import describe
from heli_jax.outputs import atomic_write_text
from heli_jax.rollout import output_bound
from heli_jax.tuning.config import TuneConfig
from heli_jax.tuning.estimators import Objective
from heli_jax.tuning.loop import TuneResult


def tuning_report(result: TuneResult, config: TuneConfig, out_dir, reference=None) -> dict:
    """Figures and ``tuning.md`` for a finished tuning run in ``out_dir``.

    ``history.png`` (objective against iteration and compute), ``gains.png`` (per-gain
    trajectories), ``bands_initial.png`` / ``bands_tuned.png`` (5/50/95% bands of z1 on the
    validation scenarios with the initial and the tuned gains).

    Returns:
      ``{"initial": validation objective at step 0, "best": ..., "best_step": ...}``.
    """
    from heli_jax.batch import simulate_batch
    from heli_jax.plotting import (
        plot_gain_trajectories,
        plot_quantile_bands,
        plot_tuning_history,
        save_figure,
    )

    out = Path(out_dir)
    param = config.parametrisation
    rows = [r for r in result.history if r.get("validation") not in (None, "")]
    best = min(rows, key=lambda r: r["validation"])
    save_figure(plot_tuning_history(result.history, "Tuning objective"), out / "history.png")
    save_figure(
        plot_gain_trajectories(result.history, param.labels(), "Tuned gains"), out / "gains.png"
    )
    objective = Objective(config, reference=reference)
    plant, hyst, x0, keys = objective.scenarios(
        config.validation_seed, np.arange(config.n_validation)
    )
    for name, gains in (("initial", config.initial), ("tuned", result.gains)):
        _, (t, z1, _) = simulate_batch(
            gains,
            config.sim,
            plant=plant,
            hysteresis=hyst,
            x0=x0,
            reference=reference,
            record_every=20,
            noise_key=keys,
        )
        save_figure(
            plot_quantile_bands(
                t,
                z1,
                np.asarray(output_bound(config.initial)),
                f"{name} gains, {config.n_validation} validation scenarios",
            ),
            out / f"bands_{name}.png",
        )
    lines = [
        "# Tuning run",
        "",
        f"Validation objective ({describe(config.weights)}, {config.n_validation} held-out "
        f"scenarios, seed {config.validation_seed}): {rows[0]['validation']:.4g} at step 0, "
        f"best {best['validation']:.4g} at step {best['step']}.",
        "",
        "| gain | initial | tuned |",
        "|---|---|---|",
    ]
    lines += [
        f"| {label} | {float(result.history[0][label]):.4g} | {float(best[label]):.4g} |"
        for label in param.labels()
    ]
    atomic_write_text(out / "tuning.md", "\n".join(lines) + "\n")
    return {"initial": rows[0]["validation"], "best": best["validation"], "best_step": best["step"]}
