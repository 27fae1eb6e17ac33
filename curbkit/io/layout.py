"""Where a run writes everything: one object owns every output path of the main job.

A run directory (``outputs/<drive>`` by default) holds the deliverables at its top and one
directory per stage artifact; every stage, the report, the recording and the CLI ask a
:class:`RunLayout` for a path instead of spelling it out::

    table2.md, table2.json, metrics.json, report.md, report/*.png, pipeline.rrd
    curbs.geojson (WGS84), curbs_utm.geojson, curbs.osm (Lanelet2), reference_curbs_utm.geojson
    associate-<semantics>/candidates.npz, association.yaml
    cluster-<semantics>-<method>/curbs.npz, clustering.yaml
    cluster-<semantics>-<method>-<filter>/filtered.npz
    evaluation/<semantics>-<method>-<filter>.json
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from curbkit.io.artifacts import Candidates, CurbClusters, FilteredCurbs
from curbkit.io.records import Combination

__all__ = ["RunLayout"]


@dataclass(frozen=True)
class RunLayout:
    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    # stage artifacts
    def association_dir(self, semantics: str) -> Path:
        return self.root / f"associate-{semantics}"

    def candidates(self, semantics: str) -> Path:
        return self.association_dir(semantics) / Candidates.FILENAME

    def cluster_dir(self, semantics: str, method: str) -> Path:
        return self.root / f"cluster-{semantics}-{method}"

    def curbs(self, semantics: str, method: str) -> Path:
        return self.cluster_dir(semantics, method) / CurbClusters.FILENAME

    def filter_dir(self, combo: Combination) -> Path:
        return self.root / f"cluster-{combo.slug}"

    def filtered(self, combo: Combination) -> Path:
        """The filtered curbs of a combination; for filter ``none``, the clusters themselves."""
        if combo.filter == "none":
            return self.curbs(combo.semantics, combo.clustering)
        return self.filter_dir(combo) / FilteredCurbs.FILENAME

    def evaluation(self, combo: Combination) -> Path:
        return self.root / "evaluation" / f"{combo.slug}.json"

    # deliverables
    @property
    def table2_md(self) -> Path:
        return self.root / "table2.md"

    @property
    def table2_json(self) -> Path:
        return self.root / "table2.json"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.json"

    @property
    def report(self) -> Path:
        return self.root / "report.md"

    @property
    def report_figures(self) -> Path:
        return self.root / "report"

    @property
    def recording(self) -> Path:
        return self.root / "pipeline.rrd"

    @property
    def reference(self) -> Path:
        return self.root / "reference_curbs_utm.geojson"

    @property
    def deliverables(self) -> tuple[Path, ...]:
        """The files a user opens, in the order the CLI lists them."""
        r = self.root
        return (self.report, self.metrics, self.table2_md, r / "curbs.geojson", r / "curbs.osm", self.recording)
