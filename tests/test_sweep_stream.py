"""``[sweep] store = "summary"``: the online summary equals the one computed from every row
(exactly where it is exact, to within a histogram bin for the quantiles), in O(chunk) memory."""

import dataclasses
import json
import tomllib

import numpy as np
import pytest
from test_sweep import EQ37

from jadrc import sweep as sw
from jadrc.cli import main
from jadrc.config.spec import parse_spec
from jadrc.sweep.stream import BINS_PER_DECADE

# eq. 3.7 without noise, over a b0 range that reaches diverging runs
SPEC = EQ37.split("[scenario.noise]")[0].replace("t_final = 2.0", "t_final = 1.5").replace(
    "t0 = 1.0", "t0 = 0.8") + """
[sweep]
samples = 3
seed = 2
trajectories = 2
rank_by = "iae"
[sweep.grid]
"controller.b0_scale" = { log = [0.1, 10.0, 4] }
"controller.wo" = { log = [5.0, 200.0, 3] }
[sweep.random]
"plant.a3" = { dist = "uniform", low = 0.5, high = 1.5 }
"""


def spec_of(store, extra=""):
    return parse_spec(tomllib.loads(SPEC.replace("[sweep]\n", f"[sweep]\nstore = '{store}'\n"
                                                 + extra)))


def test_online_summary_equals_the_summary_of_every_row():
    full = sw.run_sweep(spec_of("all"), devices=1)
    spec = spec_of("summary")
    part = sw.run_sweep(spec, devices=1, chunk=5)  # many chunks, the last one padded
    assert part.metrics is None and part.stream.N == full.size == 36
    a, b = sw.summarize(full), sw.summarize(part)
    for k in ("variations", "stable", "diverged", "unstable_not_diverged", "settled",
              "success_rate", "settled_rate"):
        assert a[k] == b[k], k
    assert 0 < a["diverged"] < a["variations"]  # the b0 range reaches runs that diverge
    bin_width = 10 ** (1 / BINS_PER_DECADE) - 1
    for name, sa in a["metrics_over_stable_runs"].items():
        sb = b["metrics_over_stable_runs"][name]
        if sa is None:
            assert sb is None
            continue
        for key in ("mean", "std", "best", "worst"):
            assert sb[key] == pytest.approx(sa[key], rel=1e-9, abs=1e-12), (name, key)
        v = np.sort(np.asarray(full.metrics[name], float)[~full.unstable])
        for p in (0.05, 0.25, 0.5, 0.75, 0.95):
            # between the two order statistics numpy interpolates, widened by one bin
            t = p * (v.size - 1)
            lo, hi = v[int(np.floor(t))], v[int(np.ceil(t))]
            q = sb[f"q{int(round(p * 100)):02d}"]
            assert lo / (1 + bin_width) - 1e-12 <= q <= hi * (1 + bin_width) + 1e-12, (name, p)
        assert sb["cvar0.9"] == pytest.approx(sa["cvar0.9"], rel=bin_width, abs=1e-12), name
    best_a, worst_a = sw.rank(full, 2)
    best_b, worst_b = sw.rank(part, 2)
    np.testing.assert_array_equal(best_a, best_b)
    np.testing.assert_array_equal(worst_a, worst_b)
    va, vb, rate_a, _ = sw.grid_map(full, "controller.b0_scale", "controller.wo", "iae")
    _, _, rate_b, mean_b = sw.grid_map(part, "controller.b0_scale", "controller.wo", "iae")
    np.testing.assert_allclose(rate_a, rate_b, rtol=0, atol=1e-15)
    # the mean of iae over the settled runs of each cell, from the rows
    ia = np.searchsorted(va, full.params["controller.b0_scale"])
    ib = np.searchsorted(vb, full.params["controller.wo"])
    for i in range(len(va)):
        for j in range(len(vb)):
            sel = (ia == i) & (ib == j) & full.settled
            want = full.metrics["iae"][sel].mean() if sel.any() else np.nan
            np.testing.assert_allclose(mean_b[i, j], want, rtol=1e-12, equal_nan=True)
    with pytest.raises(ValueError, match="no rows"):
        sw.csv_text(part)


def test_summary_store_memory_is_per_chunk():
    spec = spec_of("summary")
    big = dataclasses.replace(spec.sweep, samples=10**8 // 12)  # 10^8 variations
    assert big.size > 9 * 10**7
    est = sw.estimate(spec, big)
    # one chunk, the histograms and the Monte Carlo draws (O(samples)), not O(N)
    assert 8 * big.samples < est["result_bytes"] < 200e6
    full = dataclasses.replace(big, store="all")
    assert sw.estimate(spec, full)["result_bytes"] > 1e10


def test_cli_writes_the_summary_without_a_table(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SPEC.replace("[sweep]\n", "[sweep]\nstore = 'summary'\n"))
    out = tmp_path / "out"
    assert main(["sweep", str(p), "--out", str(out), "--quiet", "--chunk", "8"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["store"] == "summary" and s["variations"] == 36
    assert "within" in s["quantiles_note"]
    assert not (out / "variations.csv").exists()
    assert (out / "trajectories.npz").exists()
    assert (out / "heatmap_controller.b0_scale_controller.wo.png").exists()
    npz = np.load(out / "trajectories.npz")
    k = npz["index"].size  # the best settled and the worst non-diverged runs, 2 each at most
    assert 2 <= k <= 4 and npz["param_controller.wo"].size == k and npz["y"].shape[0] == k
