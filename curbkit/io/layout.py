"""Where a run writes everything: one object owns every output path of the main job.

A run directory (``outputs/<drive>`` by default) holds the deliverables a user opens at its
top and the stages' intermediate artifacts below ``stages/``; every stage, the report, the
recording and the CLI ask a :class:`RunLayout` for a path instead of spelling it out::

    report.md, metrics.json, table2.md, table2.json, report/*.png, pipeline.rrd
    curbs.geojson (WGS84), curbs_utm.geojson, curbs.osm (Lanelet2), reference_curbs_utm.geojson
    stages/associate-<semantics>/candidates.npz, association.yaml
    stages/cluster-<semantics>-<method>/curbs.npz, clustering.yaml
    stages/cluster-<semantics>-<method>-<filter>/filtered.npz
    stages/evaluation/<semantics>-<method>-<filter>.json

The stage verbs of the CLI (``associate``, ``cluster``, ``filter``) write into the same layout,
so they chain as ``run`` does; :meth:`RunLayout.of_artifact` finds the run an artifact lives in.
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

    STAGES = "stages"  # the directory of the intermediate artifacts, below the root

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @classmethod
    def of_artifact(cls, path: Path) -> RunLayout | None:
        """The run whose ``stages/`` holds ``path`` (a stage's file or directory), if it is in one."""
        p = Path(path).resolve()
        for parent in (p, *p.parents):
            if parent.name == cls.STAGES:
                return cls(parent.parent)
        return None

    # stage artifacts
    @property
    def stages(self) -> Path:
        return self.root / self.STAGES

    def association_dir(self, semantics: str) -> Path:
        return self.stages / f"associate-{semantics}"

    def candidates(self, semantics: str) -> Path:
        return self.association_dir(semantics) / Candidates.FILENAME

    def cluster_dir(self, semantics: str, method: str) -> Path:
        return self.stages / f"cluster-{semantics}-{method}"

    def curbs(self, semantics: str, method: str) -> Path:
        return self.cluster_dir(semantics, method) / CurbClusters.FILENAME

    def filter_dir(self, combo: Combination) -> Path:
        return self.stages / f"cluster-{combo.slug}"

    def filtered(self, combo: Combination) -> Path:
        """The filtered curbs of a combination; for filter ``none``, the clusters themselves."""
        if combo.filter == "none":
            return self.curbs(combo.semantics, combo.clustering)
        return self.filter_dir(combo) / FilteredCurbs.FILENAME

    def evaluation(self, combo: Combination) -> Path:
        return self.stages / "evaluation" / f"{combo.slug}.json"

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
