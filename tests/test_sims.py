"""The sims/ scripts run and reproduce what the dissertation's figures show."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _run(script, out):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, str(REPO / "sims" / script), "--out", str(out)],
                       capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, p.stderr
    return json.loads((out / "summary.json").read_text())


def test_eso_model_info_figs_1_2(tmp_path):
    s = _run("eso_model_info.py", tmp_path)
    d = np.load(tmp_path / "eso_model_info.npz")
    T = d["t"].shape[0]
    assert T == 8000
    for k in ("eso1", "eso2", "eso3"):
        assert d[f"y_{k}"].shape == (T,) and d[f"u_{k}"].shape == (T,)
        assert d[f"x_{k}"].shape == (T, 2) and d[f"xhat_{k}"].shape == (T, 3)
        assert d[f"f_{k}"].shape == (T,)
        assert not s[k]["diverged"]
    # Fig. 1 ranges (ESO1): |e_y| < 0.02, |e_ydot| < 2, |e_f| < 50
    assert s["eso1"]["max_abs_error_y"] < 0.02 and s["eso1"]["max_abs_error_ydot"] < 2.0
    assert s["eso1"]["max_abs_error_f"] < 50.0
    # errors fall with model information; ESO2 and ESO3 almost overlap
    assert s["eso1"]["rms_error_f"] > 1.5 * s["eso2"]["rms_error_f"]
    e2, e3 = s["eso2"]["rms_error_f"], s["eso3"]["rms_error_f"]
    assert abs(e2 - e3) < 0.02 * e2
    assert s["eso1"]["ise_after_disturbance"] > s["eso2"]["ise_after_disturbance"]
    assert abs(d["y_eso1"][-1] - 1.0) < 0.01 and np.abs(d["u_eso1"]).max() < 50
    for f in ("fig1_estimation_errors.png", "fig2_performance.png"):
        assert (tmp_path / f).stat().st_size > 1000


def test_motion_control_figs_4_5(tmp_path):
    s = _run("motion_control.py", tmp_path)
    d = np.load(tmp_path / "motion_control.npz")
    for k in ("t", "y_ideal", "y_comp", "y_nominal", "y_perturbed", "u_nominal", "u_perturbed"):
        assert d[k].shape == d["t"].shape
    # Fig. 4: after the ESO has learnt the dead zone, the compensated stage accelerates like the
    # ideal double integrator; the output reaches ~8 over 4 s
    assert s["fig4_max_abs_acceleration_error_after_0.2s"] < 0.02
    assert 7.0 < s["fig4_final_output"] < 8.5
    # Fig. 5: nominal and perturbed (inertia x2, 15 % torque) nearly identical, |u| < 4 V
    assert s["fig5_max_abs_output_difference"] < 0.03
    assert max(s["fig5_peak_abs_u"].values()) < 4.0
    assert abs(d["y_nominal"][-1] - 1) < 1e-3 and abs(d["y_perturbed"][-1] - 1) < 1e-3
    assert not any(s["diverged"])


def test_ogunnaike_ray_open_loop_numbers_and_hand_ddc(tmp_path):
    s = _run("ogunnaike_ray.py", tmp_path)
    ol = s["open_loop"]
    # the simulated plant's step responses read back as the published gains and dead times
    np.testing.assert_allclose(ol["gain"], ol["published_gain"], rtol=1e-6)
    np.testing.assert_allclose(ol["dead_time_min"], ol["published_dead_time_min"], atol=1e-9)
    hand = s["closed_loop"]["hand"]
    assert not hand["diverged"] and hand["stable"]
    # slow hand tuning: every loop's own Ms is small, the scaled multivariable one larger
    assert max(hand["loop_ms"]) < 1.6 < hand["ms"] < 2.5
    d = np.load(tmp_path / "ogunnaike_ray.npz")
    assert d["y_open"].shape == (4000, 3, 3) and d["y_hand"].shape[1] == 3
    # slowly: at 300 min y1 and y2 are within 10 % of their 0.01 steps, y3 within 15 % of 0.5
    assert np.all(np.abs(d["y_hand"][-1] - d["r"][-1]) < [1e-3, 1e-3, 0.075])
    for f in ("open_loop.png", "closed_loop.png"):
        assert (tmp_path / f).stat().st_size > 1000
