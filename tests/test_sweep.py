"""Sweeps: variation tables, sharded / chunked == plain vmap == loop, instability flags, memory,
the CLI end to end, and a 2-process jax.distributed run on loopback."""

import json
import os
import socket
import subprocess
import sys
import tomllib

import jax
import numpy as np
import pytest

import jadrc
from jadrc import sweep as sw
from jadrc.cli import main
from jadrc.config.spec import SpecError, parse_spec

EQ37 = """
[plant]
type = "nonlinear37"
[controller]
order = 2
b0 = 1.0
wc = 4.5
wo = 20.0
dt = 0.001
[scenario]
t_final = 2.0
[scenario.reference]
type = "step"
t0 = 0.2
[scenario.disturbance]
type = "step"
t0 = 1.0
amplitude = 2.0
[scenario.noise]
std = 0.001
"""

SWEEP = """
[sweep]
samples = 3
seed = 1
trajectories = 2
[sweep.grid]
"controller.b0_scale" = { values = [0.5, 1.0, 2.0] }
"controller.wo" = { log = [10.0, 80.0, 4] }
[sweep.random]
"plant.a3" = { dist = "uniform", low = 0.5, high = 1.5 }
"""


def spec_of(text):
    return parse_spec(tomllib.loads(text))


def test_variation_table_is_grid_times_samples():
    spec = spec_of(EQ37 + SWEEP)
    cfg = spec.sweep
    assert cfg.size == 3 * 4 * 3
    t = sw.variation_table(cfg)
    assert set(t) == {"controller.b0_scale", "controller.wo", "plant.a3"}
    assert all(len(v) == 36 for v in t.values())
    # grid-major, samples fastest; the same draws at every grid point (common random numbers)
    np.testing.assert_allclose(t["controller.b0_scale"][:12], 0.5)
    np.testing.assert_allclose(t["controller.wo"][:3], 10.0)
    np.testing.assert_allclose(t["controller.wo"][3:6], 20.0)
    np.testing.assert_allclose(t["plant.a3"][:3], t["plant.a3"][3:6])
    assert len(set(np.round(t["plant.a3"][:3], 12))) == 3
    assert np.all((t["plant.a3"] >= 0.5) & (t["plant.a3"] <= 1.5))
    # seeded
    np.testing.assert_array_equal(t["plant.a3"], sw.variation_table(cfg)["plant.a3"])


def test_sharded_and_chunked_equal_plain_vmap_and_loop():
    assert jax.local_device_count() >= 2
    spec = spec_of(EQ37 + SWEEP)
    ref = sw.run_sweep(spec, devices=1, chunk=64)  # one chunk, one device
    assert ref.chunk == 64 and ref.devices == 1
    for devices, chunk in ((2, 64), (2, 10), (1, 7)):
        r = sw.run_sweep(spec, devices=devices, chunk=chunk)
        for name, v in ref.metrics.items():
            np.testing.assert_allclose(r.metrics[name], v, rtol=1e-10, atol=1e-14, err_msg=name)
        np.testing.assert_array_equal(r.unstable, ref.unstable)
        np.testing.assert_array_equal(r.settled, ref.settled)
    # against single simulate() calls, built by hand
    table = sw.variation_table(spec.sweep)
    for i in (0, 17, 35):
        plant = jadrc.plants.Nonlinear37(a3=table["plant.a3"][i])
        c = jadrc.LADRC(2, table["controller.b0_scale"][i], 4.5, table["controller.wo"][i],
                        dt=0.001)
        m = jadrc.simulate(plant, c, save="metrics", noise_twin=True,
                           **{k: v for k, v in spec.sim_kwargs.items()}).metrics
        np.testing.assert_allclose(ref.metrics["ise"][i], m.ise[0], rtol=1e-10)
        np.testing.assert_allclose(ref.metrics["u_noise_var"][i], m.u_noise_var[0], rtol=1e-10)
        assert bool(ref.diverged[i]) == bool(m.diverged)


def test_instability_flag_on_known_cases():
    # motion stage with b0 of the wrong sign: saturated runaway that never leaves the bound
    text = open(os.path.join(os.path.dirname(__file__), "..", "tuning",
                             "sweep_motion_stage.toml")).read()
    data = tomllib.loads(text)
    data["sweep"] = {"trajectories": 0, "grid": {"controller.b0": {"values": [-25.0, 25.0]},
                                                 "plant.inertia_scale": {"values": [1.0, 2.0]}}}
    r = sw.run_sweep(parse_spec(data))
    b0 = r.params["controller.b0"]
    assert np.all(r.unstable[b0 < 0]) and not np.any(r.diverged)
    assert not np.any(r.unstable[b0 > 0]) and np.all(r.settled[b0 > 0])
    assert np.all(r.metrics["final_error"][b0 < 0] > 0.5)
    # eq. 3.7: wrong sign diverges (flagged, no NaN in any metric); the fragile tunings of the
    # dissertation diverge, the Fig. 1 tuning does not
    data = tomllib.loads(EQ37)
    data["scenario"]["t_final"] = 8.0
    data["scenario"]["disturbance"] = {"type": "pulse", "amplitude": 20.0, "period": 4.0,
                                       "width": 0.05, "delay": 4.0, "bipolar": True}
    del data["scenario"]["noise"]
    data["scenario"]["reference"]["t0"] = 1.0
    data["sweep"] = {"grid": {"controller.wc": {"values": [4.5, 6.0, 5.0]},
                              "controller.wo": {"values": [20.0, 25.0]},
                              "controller.b0": {"values": [-1.0, 1.0]}}}
    r = sw.run_sweep(parse_spec(data))
    p = r.params
    for name, v in r.metrics.items():
        assert np.all(np.isfinite(v)), name
    assert np.all(r.diverged[p["controller.b0"] < 0])
    pos = p["controller.b0"] > 0

    def at(wc, wo):
        return np.flatnonzero(pos & (p["controller.wc"] == wc) & (p["controller.wo"] == wo))[0]

    assert not r.unstable[at(4.5, 20.0)] and r.settled[at(4.5, 20.0)]
    assert r.diverged[at(6.0, 20.0)] and r.diverged[at(5.0, 25.0)]


def test_memory_is_independent_of_the_horizon():
    mem = []
    for t_final in (1.0, 8.0):
        data = tomllib.loads(EQ37 + SWEEP)
        data["scenario"]["t_final"] = t_final
        spec = parse_spec(data)
        mem.append(sw.chunk_memory(spec, spec.sweep, 4096))
    # metrics only: O(N) buffers; 7000 more steps add only the step-index vector (8 bytes a
    # step, independent of N), where a stacked trajectory would add 4096 x 7000 x 8 = 229 MB
    assert mem[1].temp_size_in_bytes - mem[0].temp_size_in_bytes <= 8 * 7000
    assert mem[1].output_size_in_bytes == mem[0].output_size_in_bytes
    assert mem[1].temp_size_in_bytes + mem[1].output_size_in_bytes < 4096 * 1000


def test_summary_csv_and_maps():
    spec = spec_of(EQ37 + SWEEP)
    r = sw.run_sweep(spec)
    s = sw.summarize(r)
    assert s["variations"] == 36 and 0 < s["success_rate"] <= 1
    st = s["metrics_over_stable_runs"]["ise"]
    v = np.sort(r.metrics["ise"][~r.unstable])
    assert st["worst"] == pytest.approx(v[-1]) and st["best"] == pytest.approx(v[0])
    k = int(np.ceil(0.1 * v.size))
    assert st["cvar0.9"] == pytest.approx(v[-k:].mean())
    assert st["q50"] == pytest.approx(np.median(v))
    rows = sw.csv_text(r).strip().splitlines()
    assert len(rows) == 37 and rows[0].startswith("index,controller.b0_scale,controller.wo")
    va, vb, rate, med = sw.grid_map(r, "controller.b0_scale", "controller.wo", "ise")
    assert rate.shape == (3, 4)
    settled = r.settled.reshape(3, 4, 3)
    np.testing.assert_allclose(rate, settled.mean(axis=2))
    best, worst = sw.rank(r, 2)
    assert r.metrics["iae"][best[0]] <= r.metrics["iae"][best[1]] <= r.metrics["iae"][worst[0]]


def test_histograms_name_each_unit_and_use_a_log_axis_only_across_a_decade():
    """Every histogram's x axis carries its metric's unit; a metric spanning under a decade gets
    a linear axis (a log axis there has no decade to label and its minor labels collide), one
    spanning more a log axis; a metric with a 2-D (MIMO) value is summed over its loops."""
    import matplotlib

    matplotlib.use("Agg")
    from jadrc.io import plotting

    rng = np.random.default_rng(0)
    metrics = {"ise": 0.25 + 0.03 * rng.random(60),  # 0.25-0.28: under a decade
               "effort": 10.0 ** rng.uniform(2, 4, 60),  # two decades
               "settling_time": rng.uniform(2.0, 5.0, 60),
               "iae": np.stack([np.full(60, 1.0), np.full(60, 2.0)], axis=1)}
    stable = np.ones(60, bool)
    stable[:5] = False
    fig = plotting.plot_histograms(metrics, stable)
    axes = {ax.get_title(): ax for ax in fig.axes if ax.get_visible()}
    assert set(axes) == set(metrics)
    assert axes["ise"].get_xscale() == "linear" and axes["effort"].get_xscale() == "log"
    assert axes["ise"].get_xlabel() == plotting.METRIC_UNITS["ise"] == "output² · s"
    assert axes["settling_time"].get_xlabel() == "s"
    assert axes["effort"].get_xlabel() == "control² · s"
    lo, hi = axes["iae"].get_xlim()
    assert 2.0 < lo < 3.0 < hi < 4.0  # 1 + 2 over the loops
    assert all(ax.get_ylabel() == "runs" for ax in fig.axes[::3] if ax.get_visible())
    assert "55 stable runs" in fig.get_suptitle()
    assert set(plotting.METRIC_UNITS) >= set(sw.METRICS)  # every metric a sweep computes


@pytest.mark.parametrize("bad, msg", [
    ('"controller.wq" = { values = [1.0] }', "not a sweepable scalar"),
    ('"controller.wo" = { values = [] }', "must not be empty"),
    ('"controller.wo" = { log = [0.0, 1.0, 3] }', "must be > 0"),
    ('"controller.wo" = { log = [1.0, 2.0] }', "[start, stop, num]"),
    ('"controller.wo" = { values = [1.0], log = [1.0, 2.0, 3] }', "exactly one"),
])
def test_bad_sweep_tables(bad, msg):
    with pytest.raises(SpecError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        spec_of(EQ37 + "[sweep]\n[sweep.grid]\n" + bad + "\n")


def test_cli_sweep_end_to_end(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text(EQ37 + SWEEP)
    out = tmp_path / "out"
    assert main(["sweep", str(p), "--out", str(out), "--quiet", "--chunk", "16"]) == 0
    assert "plant-steps/s" in capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    assert s["variations"] == 36 and s["throughput"]["plant_steps_per_s"] > 0
    assert (out / "heatmap_controller.b0_scale_controller.wo.png").stat().st_size > 1000
    assert (out / "histograms.png").is_file() and (out / "extremes.png").is_file()
    csv = np.genfromtxt(out / "variations.csv", delimiter=",", names=True)
    assert csv.shape == (36,)
    z = np.load(out / "trajectories.npz")
    assert z["y"].shape == (4, 2000, 1) and int(z["n_best"]) == 2
    assert not list(out.glob(".*tmp"))  # atomic writes leave no temporaries
    # bad input: one line, exit 2
    bad = tmp_path / "bad.toml"
    bad.write_text(EQ37 + '[sweep.grid]\n"plant.zz" = { values = [1.0] }\n')
    assert main(["sweep", str(bad), "--out", str(out)]) == 2
    assert "sweep.plant.zz" in capsys.readouterr().err
    assert main(["sweep", str(tmp_path / "nope.toml")]) == 2


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_distributed_sweep_equals_single_process(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(EQ37 + SWEEP)
    port = _free_port()
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    cmd = [sys.executable, "-m", "jadrc.cli", "sweep", str(p), "--quiet", "--no-figures",
           "--chunk", "8", "--host-devices", "1", "--coordinator", f"127.0.0.1:{port}",
           "--num-processes", "2"]
    procs = [subprocess.Popen(cmd + ["--process-id", str(i), "--out", str(tmp_path / f"o{i}")],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for i in range(2)]
    outs = [pr.communicate(timeout=240) for pr in procs]
    assert [pr.returncode for pr in procs] == [0, 0], outs[0][1].decode()[-2000:]
    assert not (tmp_path / "o1").exists()  # process 0 writes
    s = json.loads((tmp_path / "o0" / "summary.json").read_text())
    assert s["throughput"]["processes"] == 2 and s["throughput"]["devices"] == 2
    single = tmp_path / "single"
    subprocess.run([sys.executable, "-m", "jadrc.cli", "sweep", str(p), "--quiet",
                    "--no-figures", "--host-devices", "1", "--out", str(single)], env=env,
                   check=True, capture_output=True)
    a = np.genfromtxt(tmp_path / "o0" / "variations.csv", delimiter=",", names=True)
    b = np.genfromtxt(single / "variations.csv", delimiter=",", names=True)
    for name in a.dtype.names:
        np.testing.assert_allclose(a[name], b[name], rtol=1e-6, err_msg=name)


def test_sweep_page_table_parses_and_documents_every_key():
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    sec = (root / "docs" / "how-to" / "sweeps.md").read_text()
    block = re.search(r"```toml\n(.*?)```", sec, re.S).group(1)
    base = tomllib.loads((root / "tuning" / "sweep_motion_stage.toml").read_text())
    base.pop("sweep")
    spec = parse_spec({**base, **tomllib.loads(block)})
    assert spec.sweep.size == 25 * 25 * 16
    for key in sw.SWEEP_KEYS:
        assert re.search(rf"^{key} = ", block, re.M), key
