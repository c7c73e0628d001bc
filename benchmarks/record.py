"""Run a benchmark and record what it printed, with the machine, the date and the versions, as
JSON: the documentation's Benchmarks page renders these records (``docs/benchmarks/*.json``).

    python benchmarks/record.py bench_sweep.py --sizes 1681 16384
    python benchmarks/record.py --out docs/benchmarks bench_autotune.py --main-job-only

The benchmark runs in a fresh process as ``python benchmarks/<script> <args>``; a benchmark
that fails is not recorded (the exit code is passed on). The record is
``{"benchmark", "command", "date", "wall_s", "machine": {...}, "versions": {...}, "output"}``
(``versions`` as the run started: the packages, jadrc's commit and whether the work tree had
uncommitted changes)
and is written atomically to ``<out>/<script stem>.json`` (one record per benchmark: the
latest run replaces the one before).
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def machine() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = round(int(line.split()[1]) / 2**20, 1)
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "memory_gib": mem,
            "system": f"{platform.system()} {platform.machine()}"}


def versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("jadrc", "jax", "jaxlib", "numpy", "equinox", "optax", "diffrax"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    try:
        out["jadrc_commit"] = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
            text=True, check=True).stdout.strip()
        out["jadrc_dirty"] = bool(subprocess.run(
            ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, check=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        out["jadrc_commit"] = out["jadrc_dirty"] = None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks"),
                    help="directory of the records (default docs/benchmarks)")
    ap.add_argument("script", help="a benchmark in benchmarks/, e.g. bench_sweep.py")
    ap.add_argument("args", nargs=argparse.REMAINDER, help="the benchmark's own arguments")
    a = ap.parse_args(argv)
    script = HERE / a.script
    if not script.is_file() or not script.name.startswith("bench_"):
        ap.error(f"{a.script!r} is not a benchmark in {HERE} (bench_*.py)")
    cmd = [sys.executable, str(script), *a.args]
    ver = versions()  # the code the run starts from
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    sys.stdout.write(p.stdout)
    sys.stderr.write(p.stderr)
    if p.returncode != 0:
        print(f"record: {a.script} failed (exit {p.returncode}); nothing recorded",
              file=sys.stderr)
        return p.returncode
    record = {
        "benchmark": script.stem,
        "command": " ".join(["python", f"benchmarks/{script.name}", *a.args]),
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "wall_s": round(wall, 1),
        "machine": machine(),
        "versions": ver,
        "output": p.stdout,
    }
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{script.stem}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    os.replace(tmp, path)
    print(f"record: wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
