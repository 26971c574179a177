"""trajectory_metrics and metrics_markdown on constructed trajectories whose statistics are
known in closed form (no simulation)."""

import math

import numpy as np
import pytest

from heli_jax.metrics import metrics_markdown, trajectory_metrics
from heli_jax.rollout import Trajectory

DT = 1e-3
T = 20001  # t = 0, 1 ms, ..., 20 s


def _trajectory(z1, u, status=0, t_fail=math.inf, dt=DT):
    """A Trajectory holding the given z1 and u (T, 2); the other fields are filler."""
    n = len(z1)
    t = np.arange(n) * dt
    zeros2 = np.zeros((n, 2))
    return Trajectory(
        t=t,
        x=np.zeros((n, 4)),
        x_d=zeros2,
        z1=np.asarray(z1, float),
        z2=zeros2,
        u=np.asarray(u, float),
        u_act=zeros2,
        records={},
        status=np.int32(status),
        t_fail=np.float64(t_fail),
    )


def _mean_sin_squared(a, d, n):
    """(1/n) sum_{k=0}^{n-1} sin^2(a + k d), from sin^2 = (1 - cos 2x) / 2 and the closed
    form of a sum of cosines over an arithmetic progression."""
    cos_sum = math.sin(n * d) / math.sin(d) * math.cos(2 * a + (n - 1) * d)
    return 0.5 - 0.5 * cos_sum / n


def test_sampled_sines_against_their_closed_form():
    """z1 = [0.01 sin t, 0.002 sin(3 t + 0.4)] sampled at 1 ms: the steady RMS over the
    10001 samples t = 10 .. 20 s equals the closed-form discrete sum, and is near the
    continuous RMS; peaks of |z1| are those of the samples (just below the amplitude)."""
    t = np.arange(T) * DT
    z1 = np.stack([0.01 * np.sin(t), 0.002 * np.sin(3 * t + 0.4)], axis=1)
    u = np.ones((T, 2))
    m = trajectory_metrics(_trajectory(z1, u), t_steady=10.0)
    n = 10001
    want = [
        0.01 * math.sqrt(_mean_sin_squared(10.0, DT, n)),
        0.002 * math.sqrt(_mean_sin_squared(30.4, 3 * DT, n)),
    ]
    np.testing.assert_allclose(m["rms_z1_steady"], want, rtol=1e-9)
    # continuous RMS over [10, 20]: sqrt(1/2 - (sin(2 w 20 + 2p) - sin(2 w 10 + 2p)) / (4 w 10))
    cont = [
        0.01 * math.sqrt(0.5 - (math.sin(40.0) - math.sin(20.0)) / 40.0),
        0.002 * math.sqrt(0.5 - (math.sin(120.8) - math.sin(60.8)) / 120.0),
    ]
    np.testing.assert_allclose(m["rms_z1_steady"], cont, rtol=1e-3)
    # peaks: sin t reaches 1 at t = pi/2 + 2 pi j; the nearest sample is within dt/2
    assert 0.01 * math.cos(DT / 2) <= m["max_abs_z1"][0] <= 0.01
    assert 0.002 * math.cos(3 * DT / 2) <= m["max_abs_z1"][1] <= 0.002
    assert m["max_abs_u"] == [1.0, 1.0] and m["rms_u"] == pytest.approx([1.0, 1.0], rel=1e-15)


def test_steady_window_starts_at_t_steady_inclusive_and_ignores_the_transient():
    """z1 = 1 before 10 s, 2 at exactly t = 10 s, then +-0.5 alternating: the steady RMS
    is sqrt((4 + 0.25 (n - 1)) / n) over n = 10001 samples, the peak (whole horizon) 2."""
    k = np.arange(T)
    pitch = np.where(k < 10000, 1.0, 0.5 * (-1.0) ** k)
    pitch[10000] = 2.0
    yaw = np.where(k < 10000, -0.3, 0.1)
    m = trajectory_metrics(_trajectory(np.stack([pitch, yaw], 1), np.zeros((T, 2))), 10.0)
    n = 10001
    assert m["rms_z1_steady"][0] == pytest.approx(math.sqrt((4 + 0.25 * (n - 1)) / n), rel=1e-13)
    assert m["rms_z1_steady"][1] == pytest.approx(0.1, rel=1e-13)
    assert m["max_abs_z1"] == [2.0, 0.3]
    # another window: from 5 s, the transient's 1.0 and -0.3 enter
    m5 = trajectory_metrics(_trajectory(np.stack([pitch, yaw], 1), np.zeros((T, 2))), 5.0)
    n_before = 5000  # t = 5.000 .. 9.999
    want = math.sqrt((n_before * 1.0 + 4 + 0.25 * (n - 1)) / (n_before + n))
    assert m5["rms_z1_steady"][0] == pytest.approx(want, rel=1e-13)
    want_yaw = math.sqrt((n_before * 0.09 + n * 0.01) / (n_before + n))
    assert m5["rms_z1_steady"][1] == pytest.approx(want_yaw, rel=1e-13)


def test_command_statistics_over_the_whole_horizon():
    """u_p = 3 + 4 (-1)^k (7 on the (T+1)/2 even samples, -1 on the others); u_y a single
    -24 V spike: max |u| = [7, 24], RMS u = [sqrt((49 (T+1)/2 + (T-1)/2) / T), 24 / sqrt(T)]."""
    k = np.arange(T)
    u = np.zeros((T, 2))
    u[:, 0] = 3.0 + 4.0 * (-1.0) ** k
    u[1234, 1] = -24.0
    m = trajectory_metrics(_trajectory(np.zeros((T, 2)), u))
    assert m["max_abs_u"] == [7.0, 24.0]
    want = [math.sqrt((49 * (T + 1) / 2 + (T - 1) / 2) / T), 24.0 / math.sqrt(T)]
    np.testing.assert_allclose(m["rms_u"], want, rtol=1e-13)
    assert m["rms_z1_steady"] == [0.0, 0.0]


def test_status_and_failure_time():
    z = np.zeros((T, 2))
    ok = trajectory_metrics(_trajectory(z, z))
    assert ok["status"] == 0 and ok["status_text"] == "ok" and ok["t_fail"] is None
    failed = trajectory_metrics(_trajectory(z, z, status=1, t_fail=3.25))
    assert failed["status"] == 1 and failed["t_fail"] == 3.25
    assert failed["status_text"] == "output constraint violated"
    assert trajectory_metrics(_trajectory(z, z, status=2, t_fail=0.5))["status_text"] == (
        "non-finite state"
    )


def test_window_beyond_the_horizon_is_refused():
    z = np.zeros((101, 2))
    with pytest.raises(ValueError, match="t_steady"):
        trajectory_metrics(_trajectory(z, z), t_steady=0.2)  # horizon 0.1 s


def test_markdown_row_holds_the_metrics():
    k = np.arange(T)
    pitch = np.where(k < 10000, 1.0, 0.5 * (-1.0) ** k)
    z1 = np.stack([pitch, 0.1 * np.ones(T)], 1)
    u = np.stack([3.0 + 4.0 * (-1.0) ** k, np.zeros(T)], 1)
    m = trajectory_metrics(_trajectory(z1, u), 10.0)
    text = metrics_markdown({"mine": m}, 10.0)
    lines = text.strip().splitlines()
    assert len(lines) == 3 and "RMS z11 10 s+" in lines[0]
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    assert cells[0] == "mine" and cells[-1] == "ok"
    assert [float(c) for c in cells[1:5]] == pytest.approx([1.0, 0.1, 0.5, 0.1], rel=1e-3)
    assert [float(c) for c in cells[5:9]] == pytest.approx([7.0, 0.0, m["rms_u"][0], 0.0], abs=6e-3)
