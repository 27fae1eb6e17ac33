"""The outlier filters on real-like candidates: single sweeps, every return in a 2 m band round the curb.

``python benchmarks/bench_real_like.py``: :func:`curbkit.stages.robustness.real_like_robustness`
over 16 / 32 / 64 / 128 beams, straight and bent streets (radius 30 and 80 m) and three streets
(crown, sidewalk slope, curb height, sensor height), 72 curbs; per method the mean precision,
recall and F1 of the kept points against the true curb (within 0.25 m of the edge), the curbs
emptied and the mean axis error, with each method's time.  Results in
``outputs/benchmarks/bench_real_like.json``.
"""

from __future__ import annotations

import time

from common import write_result

from curbkit.stages.robustness import real_like_robustness, summarise_real_like


def main() -> None:
    t = time.perf_counter()
    rows = real_like_robustness()
    summary = summarise_real_like(rows)
    print("method               precision  recall     F1   emptied   axis error (m)")
    for r in summary:
        print(
            f"{r['method']:20s} {r['precision']:9.3f} {r['recall']:7.3f} {r['f1']:6.3f} "
            f"{r['emptied']:4d}/{r['curbs']:<4d} {r['axis_error_m']:10.3f}"
        )
    print(f"{time.perf_counter() - t:.0f} s")
    write_result("bench_real_like", {"summary": summary, "rows": rows})


if __name__ == "__main__":
    main()
