"""A tuning strategy written by a user: Nelder-Mead as an ``hj.Strategy``.

    [optimiser]
    name = "examples.nelder_mead:nelder_mead"   # with options: step = 0.2
    heli-jax tune --config FILE.toml --out DIR   # from the repository root

The state is the simplex (n + 1, n) and its values; its first step evaluates the simplex
(one batch), every later step is one Nelder-Mead iteration (Nelder & Mead, 1965; the
standard coefficients 1, 2, 1/2, 1/2): a reflection, then an expansion or a contraction,
or a shrink (one batch).
"""

import numpy as np

import heli_jax as hj


def nelder_mead(step: float = 0.2) -> hj.Strategy:
    """Nelder-Mead from a simplex of x0 and x0 + step e_i."""

    def init(problem, x0, key):
        simplex = np.vstack([x0, x0 + step * np.eye(len(x0))])
        f = np.full(len(simplex), np.inf)
        return {
            "x": np.asarray(x0, float),
            "simplex": simplex,
            "f": f,
            "started": np.asarray(False),
        }

    def step_(problem, state, key):
        s, f = np.array(state["simplex"]), np.array(state["f"])
        if not state["started"]:  # the first step: the simplex itself
            f = np.nan_to_num(problem.population(s), nan=np.inf)
            xs, values = s, f
        else:
            centre = s[:-1].mean(axis=0)
            r = centre + (centre - s[-1])
            fr = problem.value(r)
            xs, values = [r], [fr]
            if fr < f[0]:
                e = centre + 2 * (centre - s[-1])
                fe = problem.value(e)
                s[-1], f[-1] = (e, fe) if fe < fr else (r, fr)
                xs, values = [r, e], [fr, fe]
            elif fr < f[-2]:
                s[-1], f[-1] = r, fr
            else:
                c = centre + 0.5 * (s[-1] - centre)
                fc = problem.value(c)
                xs, values = [r, c], [fr, fc]
                if fc < f[-1]:
                    s[-1], f[-1] = c, fc
                else:
                    s[1:] = s[0] + 0.5 * (s[1:] - s[0])
                    f[1:] = np.nan_to_num(problem.population(s[1:]), nan=np.inf)
                    xs, values = np.vstack([xs, s[1:]]), np.concatenate([values, f[1:]])
        order = np.argsort(f)
        s, f = s[order], f[order]
        state = {"x": s[0], "simplex": s, "f": f, "started": np.asarray(True)}
        return state, {"x": np.atleast_2d(xs), "values": np.asarray(values), "point": s[0]}

    return hj.Strategy("nelder_mead", init, step_, (("step", step),))
