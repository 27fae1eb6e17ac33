"""The evaluation pipeline end to end on the ci drive (one semantic source and method, for time)."""

import json

import numpy as np

from curbkit.io.curbmap import load_curbs
from curbkit.pipeline import run_pipeline


def test_pipeline_on_the_ci_drive(ci_drive_dir, ci_candidates, tmp_path):
    out = tmp_path / "run"
    (out / "associate-oracle").mkdir(parents=True)
    for f in ci_candidates.parent.iterdir():  # reuse the session's candidates: same config, same key
        if f.is_file():
            (out / "associate-oracle" / f.name).write_bytes(f.read_bytes())
    m = run_pipeline(ci_drive_dir, out, semantics=("oracle",), methods=("dbscan",), progress=False,
                     main=("oracle", "dbscan", "delaunay"), recording=False)
    rows = {r["filter"]: r for r in m["combinations"]}
    assert set(rows) == {"none", "delaunay", "ransac"}
    for r in rows.values():
        assert 0 < r["precision@0.2"] <= 1 and 0 < r["completeness"] <= 1 and r["chamfer_auto_m2"] > 0
        assert r["detections"] > 1000
    # filtering removes points and raises precision
    assert rows["delaunay"]["detections"] < rows["none"]["detections"]
    assert rows["delaunay"]["precision@0.2"] > rows["none"]["precision@0.2"]
    table = (out / "table2.md").read_text()
    assert table.count("| oracle | dbscan |") == 3
    assert json.loads((out / "metrics.json").read_text())["combinations"]
    # the exported map is the main combination's curves, and it reads back
    curves = load_curbs(out / "curbs_utm.geojson", m["summary"].get("epsg", 32633))
    assert len(curves) >= rows["delaunay"]["curbs_found"]
    assert rows["delaunay"]["curve_precision@0.2"] > 0.5 and (out / "report.md").is_file()
