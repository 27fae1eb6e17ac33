"""Each clustering method's defaults, chosen by one search on a training drive.

``python benchmarks/search_clustering.py [--preset default] [--seed 1] [--semantics model]``: the
drive (generated once, cached in ``data/drives/<preset>-seed<seed>``), the association stage with
one semantic source (into ``outputs/<preset>-seed<seed>-main``, shared with ``bench_seeds.py``),
then :func:`curbkit.stages.tuning.search_clustering` over :data:`curbkit.stages.tuning.SEARCH_GRID`
(resumable); prints every parameter set's scores and each method's pick.  Results in
``outputs/benchmarks/search_clustering.json`` and ``search_clustering.png``.  The defaults in
``curbkit.algorithms.clustering`` are this script's picks with its default arguments.
"""

from __future__ import annotations

import argparse
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from common import write_result  # noqa: E402

from curbkit.io.drive import Drive  # noqa: E402
from curbkit.io.layout import RunLayout  # noqa: E402
from curbkit.paths import drive_dir, outputs_dir  # noqa: E402
from curbkit.report.plots import plot_clustering_search  # noqa: E402
from curbkit.sim.config import load_drive_config  # noqa: E402
from curbkit.sim.drive import generate_drive  # noqa: E402
from curbkit.stages.association import AssociationConfig, run_associate  # noqa: E402
from curbkit.stages.tuning import best_parameters, search_clustering  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--semantics", default="model")
    args = ap.parse_args()
    t = time.perf_counter()
    path = generate_drive(load_drive_config(args.preset, seed=args.seed), drive_dir(args.preset, args.seed))
    out = outputs_dir() / f"{path.name}-main"
    with Drive.open(path) as drive:
        where = RunLayout(out).association_dir(args.semantics)
        cands = run_associate(AssociationConfig(semantics=args.semantics), drive, where)
        curbs = drive.curbs
    rows = search_clustering(cands, curbs, outputs_dir() / "benchmarks" / "search_clustering_rows.json")
    best = best_parameters(rows)
    head = ("score", "purity", "compl", "found/GT", "P@0.2", "pieces", "s")
    print(f"{'method':14s} " + " ".join(f"{h:>8s}" for h in head) + "  parameters")
    for r in rows:
        mark = "*" if best[r["method"]] is r else " "
        cells = (r["score"], r["purity"], r["completeness"], r["count_ratio"], r["precision@0.2"])
        cells += (r["frame_fragmentation"], r["seconds"])
        print(f"{r['method']:13s}{mark} " + " ".join(f"{c:8.3f}" for c in cells) + f"  {r['overrides']}")
    fig, ax = plt.subplots(figsize=(7, 5))
    plot_clustering_search(rows, best, ax=ax)
    ax.set_title(f"clustering search: {path.name}, {args.semantics} candidates")
    fig.savefig(outputs_dir() / "benchmarks" / "search_clustering.png", dpi=110, bbox_inches="tight")
    write_result(
        "search_clustering",
        {
            "drive": path.name,
            "semantics": args.semantics,
            "best": {m: r["overrides"] for m, r in best.items()},
            "rows": rows,
        },
    )
    print(f"{time.perf_counter() - t:.0f} s")


if __name__ == "__main__":
    main()
