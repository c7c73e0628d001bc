"""Execute every notebook in notebooks/ in place, at the full size (JADRC_SMALL unset), so the
committed files carry their outputs and figures; reports each file's size (the aim: under
about 1 MB each) and wall time.  The tests re-execute them at the small size regardless.

    python docs/execute_notebooks.py [NAME ...]      (names without .ipynb; default: all)
"""

import os
import sys
import tempfile
import time
from pathlib import Path

import nbclient
import nbformat

ROOT = Path(__file__).resolve().parents[1]


def main():
    names = sys.argv[1:]
    paths = sorted((ROOT / "notebooks").glob("*.ipynb"))
    if names:
        paths = [p for p in paths if p.stem in names]
    os.environ.pop("JADRC_SMALL", None)
    os.environ.pop("MPLBACKEND", None)  # the kernel's inline backend shows the figures
    for p in paths:
        t0 = time.time()
        nb = nbformat.read(p, as_version=4)
        with tempfile.TemporaryDirectory() as work:  # whatever a notebook writes stays there
            nbclient.NotebookClient(nb, timeout=1800, kernel_name="python3",
                                    resources={"metadata": {"path": work}}).execute()
        tmp = p.with_suffix(".ipynb.tmp")
        nbformat.write(nb, tmp)
        os.replace(tmp, p)
        print(f"{p.name}: {p.stat().st_size / 1e6:.2f} MB, {time.time() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
