"""The notebooks rendered for reading without running anything: ``python docs/render_notebooks.py [NAME ...]``
(``make docs``, after ``make run``).

Each notebook of ``notebooks/`` (or those named: ``01_train_segmenter``) is executed in its default mode
(``FULL = False``, the default drive: ``CURBKIT_PRESET`` is cleared) and written with its outputs to
``docs/notebooks/<name>.html``; the wall time of each goes to ``docs/notebooks/times.json``, which the
README's notebook table quotes.  A notebook that fails stops the script, named, and leaves the earlier
renders as they were.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import nbformat
from nbconvert import HTMLExporter
from nbconvert.preprocessors import ExecutePreprocessor
from tqdm.auto import tqdm

from curbkit.io.files import atomic_write_json, atomic_write_text

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "notebooks"


def main() -> None:
    names = sys.argv[1:]
    paths = sorted((ROOT / "notebooks").glob("*.ipynb"))
    if names:
        paths = [p for p in paths if p.stem in names]
        missing = set(names) - {p.stem for p in paths}
        if missing:
            sys.exit(f"render_notebooks: no notebook {sorted(missing)} in notebooks/")
    os.environ.pop("CURBKIT_PRESET", None)  # the default drive, as a user opens them
    times_path = OUT / "times.json"
    times = json.loads(times_path.read_text()) if times_path.exists() else {}
    for path in tqdm(paths, desc="render notebooks", unit="notebook"):
        nb = nbformat.read(path, as_version=4)
        t = time.perf_counter()
        runner = ExecutePreprocessor(timeout=None, kernel_name="python3")
        runner.preprocess(nb, {"metadata": {"path": str(path.parent)}})
        seconds = time.perf_counter() - t
        html, _ = HTMLExporter().from_notebook_node(nb)
        atomic_write_text(OUT / f"{path.stem}.html", html)
        times[path.stem] = {
            "seconds": round(seconds, 1),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "date": time.strftime("%Y-%m-%d"),
        }
        atomic_write_json(times_path, times)
        print(f"{path.stem}: {seconds:.0f} s -> {OUT / (path.stem + '.html')}")


if __name__ == "__main__":
    main()
