"""The evaluation pipeline end to end on the ci drive (one semantic source and method, for time)."""

import json
from dataclasses import replace

import numpy as np
from shapely.geometry import LinearRing, LineString

from curbkit.io.artifacts import Candidates, CurbClusters
from curbkit.io.curbmap import load_curbs
from curbkit.io.drive import Drive
from curbkit.io.layout import RunLayout
from curbkit.pipeline import PipelineConfig, load_run, main_job, run_pipeline
from curbkit.stages import clustering as clustering_stage
from curbkit.stages import filtering as filtering_stage


def test_pipeline_on_the_ci_drive(ci_drive_dir, seeded_run, tmp_path, monkeypatch):
    out = seeded_run
    config = PipelineConfig(
        semantics=("oracle",), methods=("dbscan",), main=("oracle", "dbscan", "delaunay"), recording=False
    )
    result = run_pipeline(ci_drive_dir, out, config, progress=False)
    rows = {r.combination.filter: r for r in result.rows}
    assert set(rows) == {"none", "delaunay", "ransac"}
    for r in rows.values():
        assert 0 < r.points.at(0.2).precision <= 1 and 0 < r.points.completeness <= 1 and r.chamfer_auto_mean_m2 > 0
        assert r.detections > 1000
    # filtering removes points and raises precision
    assert rows["delaunay"].detections < rows["none"].detections
    assert rows["delaunay"].points.at(0.2).precision > rows["none"].points.at(0.2).precision
    table = (out / "table2.md").read_text()
    assert table.count(" oracle | dbscan |") == 3 and "| ★ oracle | dbscan | delaunay |" in table  # main marked
    assert "| paper (real data) | dbscan | delaunay | 14.753 |" in table and "↓" in table
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["curbkit_version"] and saved["config"]["main"] == ["oracle", "dbscan", "delaunay"]
    assert str(tmp_path) not in (out / "report.md").read_text()  # relative paths: the report reads anywhere
    assert saved["combinations"] == [r.to_json() for r in result.rows]
    # the exported map is the main combination's curves, and it reads back in the drive's CRS
    with Drive.open(ci_drive_dir) as d:
        epsg = d.epsg
    assert epsg == 32633  # the built-in drive lies in UTM zone 33N
    curves = load_curbs(out / "curbs_utm.geojson", epsg)
    assert len(curves) >= rows["delaunay"].curbs_found
    assert rows["delaunay"].curves.at(0.2).precision > 0.5 and (out / "report.md").is_file()
    # no exported curve crosses itself (before filter version 12: 3 of 21 here, hooks and folds)
    tangled = [c.id for c in curves if not LineString(c.points_utm[:, :2]).is_simple]
    assert not tangled
    # what a map team reads: detection ids, lengths, step heights, support, rings, rounded coordinates, the datum
    doc = json.loads((out / "curbs_utm.geojson").read_text())
    assert doc["vertical_datum"].startswith("built-in drive")
    for f in doc["features"]:
        p, xyz = f["properties"], np.array(f["geometry"]["coordinates"])
        assert p["id"].startswith("det_") and p["length_m"] > 0 and p["support_points"] > 0
        assert p["height_m"] is None or 0 < p["height_m"] < 0.5
        assert np.allclose(xyz, np.round(xyz, 2))  # 1 cm
        if p["closed"]:
            assert LinearRing(xyz[:, :2]).is_ring
    wgs = json.loads((out / "curbs.geojson").read_text())["features"][0]["geometry"]["coordinates"][0]
    assert all(len(f"{v:.10f}".rstrip("0").split(".")[1]) <= 7 for v in wgs[:2])  # 1e-7 degrees
    # the intermediate artifacts sit below stages/, the deliverables at the top
    assert (out / "stages" / "cluster-oracle-dbscan-delaunay" / "filtered.npz").is_file()
    assert not [p.name for p in out.iterdir() if p.is_dir() and p.name.startswith(("associate-", "cluster-"))]
    # a finished run reads back without running or writing anything; another config does not match it
    stamp = (out / "metrics.json").stat().st_mtime_ns
    again = main_job(ci_drive_dir, out, replace(config, recording=True, jobs=1), progress=False)
    assert (out / "metrics.json").stat().st_mtime_ns == stamp and again.metrics == saved
    assert [r.to_json() for r in again.rows] == saved["combinations"]
    assert load_run(out, ci_drive_dir, replace(config, filters=("none", "ransac"))) is None
    assert load_run(out, tmp_path, config) is None  # another drive
    # a new filter or clustering algorithm, its parameters the same: the stages run again (before, the
    # fleet's drives kept the previous filter's curves)
    for stage in (filtering_stage, clustering_stage):
        with monkeypatch.context() as m:
            m.setattr(stage, "ALGORITHM_VERSION", stage.ALGORITHM_VERSION + 1)
            assert load_run(out, ci_drive_dir, config) is None
    assert load_run(out, ci_drive_dir, config) is not None
    # the clusters label the candidates they came from (what the notebooks read instead of re-clustering)
    layout = RunLayout(out)
    clusters = CurbClusters.load(layout.curbs("oracle", "dbscan"))
    labels = clusters.candidate_labels(len(Candidates.load(layout.candidates("oracle"))))
    assert (labels >= 0).sum() == len(clusters.points_utm) and np.array_equal(labels[clusters.candidate], clusters.curb)
