"""The stages' artifacts: one base for every ``.npz`` a stage writes, and one stage key.

An artifact is a few *tables* of numpy arrays plus a JSON ``meta``.  Each table has a schema
(field -> dtype and trailing shape) and every field of a table has one length; the base
:class:`Artifact` saves (atomically), loads (no pickles), validates (missing fields, dtypes,
shapes, lengths: always, with the file and the field named), selects rows and concatenates.
The artifacts (field tables in their docstrings):

* :class:`Candidates` (``candidates.npz``, association stage): one row per curb candidate point,
  one ``frames_*`` row per frame;
* :class:`CurbClusters` (``curbs.npz``, clustering stage): points that belong to a curb, one
  ``curbs_*`` row per curb;
* :class:`FilteredCurbs` (``filtered.npz``, filtering stage): every curb's inlier points, the
  axis polylines' vertices (``axis_*``), one ``curbs_*`` row per curb.

:func:`stage_key` is the one cache key of every stage: a digest of the stage's name, its config,
its algorithm version and the keys of the artifacts it reads (each artifact carries its own key
in ``meta["key"]``), so a change anywhere upstream reruns exactly what depends on it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, NamedTuple

import numpy as np

from curbkit.config import to_dict
from curbkit.errors import CurbkitError
from curbkit.geometry.arrays import group_rows
from curbkit.io.files import save_npz

__all__ = [
    "Artifact",
    "ArtifactError",
    "COVERAGE_FILE",
    "load_coverage",
    "Coverage",
    "Table",
    "stage_key",
    "intact",
    "read_key",
    "Candidates",
    "CandidatesError",
    "CurbClusters",
    "CurbClustersError",
    "FilteredCurbs",
    "FilteredCurbsError",
]


log = logging.getLogger(__name__)


class ArtifactError(CurbkitError, ValueError):
    """A stage artifact that cannot be used; names the file and the field."""


def stage_key(stage: str, config, version: int, upstream: list[str] | tuple = ()) -> str:
    """The cache key of a stage's result (see the module docstring)."""
    payload = {"stage": stage, "config": to_dict(config), "version": version, "upstream": list(upstream)}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:16]


_DAMAGED = (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile, zlib.error)


def intact(path: str | Path) -> bool:
    """Whether the artifact file is whole: a readable zip whose every member matches its CRC32 (a
    truncated, overwritten or bit-flipped file is not; reading it costs one pass over its bytes)."""
    try:
        with zipfile.ZipFile(path) as z:
            return z.testzip() is None
    except _DAMAGED:
        return False


def read_meta(path: str | Path, verify: bool = False) -> dict | None:
    """The ``meta`` of an artifact file without loading its arrays (None when missing or damaged;
    ``verify``: also None when any array fails its checksum, :func:`intact`)."""
    if verify and not intact(path):
        if Path(path).exists():
            log.warning("%s is damaged (truncated or corrupt): it is recomputed", path)
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return json.loads(str(z["meta"]))
    except _DAMAGED:
        return None


def read_key(path: str | Path) -> str | None:
    """The ``meta["key"]`` of an intact artifact file: what a stage compares with its own key before
    it reuses a cached result (None when missing, damaged or without a key, so it is recomputed)."""
    meta = read_meta(path, verify=True)
    return meta.get("key") if isinstance(meta, dict) else None


def upstream_key(path: str | Path) -> str:
    """What a downstream stage keys on: the artifact's own key, or, for a file without one (written
    by hand or by an older curbkit), a digest of its bytes."""
    key = read_key(path)
    if key:
        return key
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return "sha256:" + h.hexdigest()[:16]


@dataclass(frozen=True)
class Table:
    """One table of an artifact: its fields' dtypes and trailing shapes (dtype ``"U"``: any string),
    stored under ``prefix + name``."""

    fields: dict
    prefix: str = ""


def _check(path, table: Table, arrays: dict, what: str, error: type[Exception]) -> None:
    missing = [table.prefix + k for k in table.fields if k not in arrays]
    if missing:
        raise error(f"{path}: missing field(s) {missing}")
    for k, (dtype, shape) in table.fields.items():
        a = arrays[k]
        ok = a.dtype.kind == "U" if dtype == "U" else a.dtype == dtype
        if not ok or a.shape[1:] != tuple(shape):
            want = "strings" if dtype == "U" else np.dtype(dtype)
            raise error(
                f"{path}: field '{table.prefix}{k}': expected {want} of shape (N, {shape}), got {a.dtype} {a.shape}"
            )
    n = {len(arrays[k]) for k in table.fields}
    if len(n) > 1:
        raise error(f"{path}: {what} have different lengths {sorted(n)}")


class Artifact:
    """Base of the stage artifacts: subclasses name their tables (``TABLES``: attribute ->
    :class:`Table`; each subclass's constructor takes them by those names, then ``meta``);
    the first table holds the rows ``select`` picks."""

    TABLES: ClassVar[dict[str, Table]] = {}
    FORMAT_VERSION: ClassVar[int] = 1
    ERROR: ClassVar[type[Exception]] = ArtifactError
    FILENAME: ClassVar[str] = "artifact.npz"  # the name a stage gives the file in its directory
    HINT: ClassVar[str] = "artifact not found"
    meta: dict

    def __len__(self) -> int:
        first = next(iter(self.TABLES))
        name = next(iter(self.TABLES[first].fields))
        return len(getattr(self, first)[name])

    def validate(self, path: str | Path = "<memory>") -> None:
        for attr, table in self.TABLES.items():
            _check(path, table, getattr(self, attr), f"{table.prefix or attr} fields", self.ERROR)

    def save(self, path: str | Path) -> None:
        self.validate(path)
        arrays = {}
        for attr, table in self.TABLES.items():
            arrays.update({table.prefix + k: v for k, v in getattr(self, attr).items()})
        save_npz(path, arrays, {"format_version": self.FORMAT_VERSION, **self.meta})

    @classmethod
    def load(cls, path: str | Path):
        path = Path(path)
        if not path.is_file():
            raise cls.ERROR(f"{path}: {cls.HINT}")
        try:
            with np.load(path, allow_pickle=False) as z:
                if "meta" not in z.files:
                    raise cls.ERROR(f"{path}: missing field(s) ['meta']")
                tables = {}
                for attr, table in cls.TABLES.items():
                    got = {k: z[table.prefix + k] for k in table.fields if table.prefix + k in z.files}
                    _check(path, table, got, f"{table.prefix or attr} fields", cls.ERROR)
                    tables[attr] = got
                meta = json.loads(str(z["meta"]))
        except ArtifactError:
            raise
        except _DAMAGED as e:
            raise cls.ERROR(
                f"{path}: damaged or truncated ({type(e).__name__}: {e}); re-run the stage that writes it"
            ) from None
        out = cls(meta=meta, **tables)
        out.check_ids(path)
        return out

    def check_ids(self, path: str | Path) -> None:
        """Cross-table checks of a subclass (ids in range); none by default."""

    def select(self, mask: np.ndarray):
        """The artifact with the first table's rows ``mask`` (boolean or indices); other tables as they are."""
        first = next(iter(self.TABLES))
        tables = {
            a: ({k: v[mask] for k, v in getattr(self, a).items()} if a == first else getattr(self, a))
            for a in self.TABLES
        }
        return type(self)(meta=self.meta, **tables)

    @classmethod
    def concatenate(cls, parts: list, meta: dict):
        """Every table of ``parts`` end to end (ids are not renumbered)."""
        tables = {}
        for attr, table in cls.TABLES.items():
            tables[attr] = {
                k: np.concatenate([np.zeros((0, *shape), _dtype(dtype)), *(getattr(p, attr)[k] for p in parts)]).astype(
                    _dtype(dtype)
                )
                for k, (dtype, shape) in table.fields.items()
            }
        return cls(meta=meta, **tables)


def _dtype(dtype):
    return np.str_ if dtype == "U" else dtype


class CandidatesError(ArtifactError):
    pass


class Candidates(Artifact):
    """Curb candidates of a drive, ``candidates.npz`` (one row per candidate point):

    ================  ===========  ===============================================================
    ``points_utm``    (N, 3) f8    position in UTM (E, N, up), metres, float64
    ``points_base``   (N, 3) f4    position in the base frame at the frame's camera time
    ``frame``         (N,) i4      frame index (camera trigger)
    ``stamp``         (N,) f8      camera time of that frame, s since ``t0_ns``
    ``point_time``    (N,) f8      the lidar point's own firing time, s since ``t0_ns``
    ``camera``        (N,) u1      index into ``meta.cameras``: the camera that saw it closest to a curb pixel
    ``lidar``         (N,) u1      index into ``meta.lidars``
    ``pixel_dist``    (N,) f4      distance to the nearest curb pixel in that camera (px)
    ``uv``            (N, 2) f4    its pixel in that camera
    ``range_m``       (N,) f4      its distance from that camera (m)
    ``label``         (N,) u1      the lidar point's ground-truth class (built-in drives), 255 unknown
    ``frames_*``      (F,) ...     per frame: ``index``, ``stamp``, ``points``, ``in_view``, ``occluded``,
                                   ``candidates``, ``dropped_time``, ``dropped_nonfinite``
    ``meta``          str          JSON: format_version, key, cameras, lidars, epsg, local_origin_utm,
                                   t0_ns, drive, config, events
    ================  ===========  ===============================================================
    """

    TABLES: ClassVar[dict[str, Table]] = {
        "points": Table(
            {
                "points_utm": (np.float64, (3,)),
                "points_base": (np.float32, (3,)),
                "frame": (np.int32, ()),
                "stamp": (np.float64, ()),
                "point_time": (np.float64, ()),
                "camera": (np.uint8, ()),
                "lidar": (np.uint8, ()),
                "pixel_dist": (np.float32, ()),
                "uv": (np.float32, (2,)),
                "range_m": (np.float32, ()),
                "label": (np.uint8, ()),
            }
        ),
        "frames": Table(
            {
                "index": (np.int32, ()),
                "stamp": (np.float64, ()),
                "points": (np.int64, ()),
                "in_view": (np.int64, ()),
                "occluded": (np.int64, ()),
                "candidates": (np.int64, ()),
                "dropped_time": (np.int64, ()),
                "dropped_nonfinite": (np.int64, ()),
            },
            "frames_",
        ),
    }
    ERROR: ClassVar[type[Exception]] = CandidatesError
    FILENAME: ClassVar[str] = "candidates.npz"
    HINT: ClassVar[str] = "candidates file not found (run `python -m curbkit associate`)"

    def __init__(self, points: dict, frames: dict, meta: dict | None = None):
        self.points, self.frames, self.meta = points, frames, dict(meta or {})

    def __getattr__(self, name: str) -> np.ndarray:  # the point fields as attributes: ``c.points_utm``
        points = self.__dict__.get("points")
        if points is not None and name in points:
            return points[name]
        raise AttributeError(name)


class CurbClustersError(ArtifactError):
    pass


class CurbClusters(Artifact):
    """Curbs of a drive, ``curbs.npz``:

    =====================  ===========  ==========================================================
    ``points_utm``         (N, 3) f8    every candidate point that belongs to a curb, UTM, metres
    ``curb``               (N,) i4      its curb id (index into the ``curbs_*`` arrays)
    ``candidate``          (N,) i8      its row in ``candidates.npz`` (all provenance is there)
    ``frame``              (N,) i4      frame index (camera trigger) it was found in
    ``stamp``              (N,) f8      camera time of that frame, s since ``t0_ns``
    ``camera``, ``lidar``  (N,) u1      indices into ``meta.cameras`` / ``meta.lidars``
    ``label``              (N,) u1      the lidar point's ground-truth class (built-in drives), 255 unknown
    ``curbs_points``       (C,) i8      points per curb
    ``curbs_first_frame``  (C,) i4      first and last frame that saw it
    ``curbs_last_frame``   (C,) i4
    ``curbs_closed``       (C,) bool    a closed ring (an island)
    ``curbs_lowered``      (C,) bool    a lowered curb (driveway, crossing), by its measured step height
    ``curbs_height_m``     (C,) f4      median step height across the curb (NaN where not measurable)
    ``curbs_length_m``     (C,) f4      length of its principal path
    ``meta``               str          JSON: format_version, key, candidates file, epsg, local_origin_utm,
                                        t0_ns, cameras, lidars, config, noise (candidates in no curb)
    =====================  ===========  ==========================================================
    """

    TABLES: ClassVar[dict[str, Table]] = {
        "points": Table(
            {
                "points_utm": (np.float64, (3,)),
                "curb": (np.int32, ()),
                "candidate": (np.int64, ()),
                "frame": (np.int32, ()),
                "stamp": (np.float64, ()),
                "camera": (np.uint8, ()),
                "lidar": (np.uint8, ()),
                "label": (np.uint8, ()),
            }
        ),
        "curbs": Table(
            {
                "points": (np.int64, ()),
                "first_frame": (np.int32, ()),
                "last_frame": (np.int32, ()),
                "closed": (np.bool_, ()),
                "lowered": (np.bool_, ()),
                "height_m": (np.float32, ()),
                "length_m": (np.float32, ()),
            },
            "curbs_",
        ),
    }
    ERROR: ClassVar[type[Exception]] = CurbClustersError
    FILENAME: ClassVar[str] = "curbs.npz"
    HINT: ClassVar[str] = "curbs file not found (run `python -m curbkit cluster`)"

    def __init__(self, points: dict, curbs: dict, meta: dict | None = None):
        self.points, self.curbs, self.meta = points, curbs, dict(meta or {})

    def __len__(self) -> int:
        return len(self.curbs["points"])

    @property
    def points_utm(self) -> np.ndarray:
        return self.points["points_utm"]

    @property
    def curb(self) -> np.ndarray:
        return self.points["curb"]

    @property
    def candidate(self) -> np.ndarray:
        """(N,) i8: each curb point's row in the candidates it was clustered from."""
        return self.points["candidate"]

    def curb_points(self, i: int) -> np.ndarray:
        """(n, 3) UTM points of curb ``i``."""
        return self.points_utm[self.curb == i]

    def candidate_labels(self, n_candidates: int) -> np.ndarray:
        """(n_candidates,) i4: the curb id of every row of the candidates these curbs were
        clustered from, -1 where a candidate is in no curb (the labels the tracker returned)."""
        labels = np.full(n_candidates, -1, np.int32)
        labels[self.candidate] = self.curb
        return labels

    def groups(self) -> list[np.ndarray]:
        """Row indices of every curb, in curb order."""
        return group_rows(self.curb, len(self))

    def check_ids(self, path) -> None:
        c = self.points["curb"]
        if len(c) and (c.min() < 0 or c.max() >= len(self)):
            raise self.ERROR(f"{path}: field 'curb': ids must lie in [0, {len(self)})")


class FilteredCurbsError(ArtifactError):
    pass


class FilteredCurbs(Artifact):
    """Each curb's inlier points and axis polylines, ``filtered.npz``:

    =====================  ===========  ==========================================================
    ``points_utm``         (N, 3) f8    the inlier points of every curb, UTM, metres
    ``curb``               (N,) i4      their curb id (as in ``curbs.npz``)
    ``candidate``          (N,) i8      their row in ``candidates.npz``
    ``axis_utm``           (M, 3) f8    the axis polylines (medial axis / fitted curve), curb after curb
    ``axis_curb``          (M,) i4      the curb each axis vertex belongs to (vertices in order)
    ``axis_piece``         (M,) i4      which of the curb's polylines: 0 the axis, 1.. further pieces
                                        (Delaunay filtering of a branching curb; a ring, an island
                                        beside the curb, repeats its first vertex at its end)
    ``curbs_points_in``    (C,) i8      points before filtering
    ``curbs_points_kept``  (C,) i8      inliers
    ``curbs_closed``       (C,) bool    the axis is a closed loop (an island)
    ``curbs_lowered``      (C,) bool    copied from ``curbs.npz``
    ``curbs_status``       (C,) str     "ok", or why the curb could not be filtered (kept whole)
    ``meta``               str          JSON: format_version, key, method, params, curbs file, epsg,
                                        local origin
    =====================  ===========  ==========================================================
    """

    TABLES: ClassVar[dict[str, Table]] = {
        "points": Table({"points_utm": (np.float64, (3,)), "curb": (np.int32, ()), "candidate": (np.int64, ())}),
        "axes": Table({"utm": (np.float64, (3,)), "curb": (np.int32, ()), "piece": (np.int32, ())}, "axis_"),
        "curbs": Table(
            {
                "points_in": (np.int64, ()),
                "points_kept": (np.int64, ()),
                "closed": (np.bool_, ()),
                "lowered": (np.bool_, ()),
                "status": ("U", ()),
            },
            "curbs_",
        ),
    }
    FORMAT_VERSION: ClassVar[int] = 2
    ERROR: ClassVar[type[Exception]] = FilteredCurbsError
    FILENAME: ClassVar[str] = "filtered.npz"
    HINT: ClassVar[str] = "filtered curbs file not found (run `python -m curbkit filter`)"

    def __init__(self, points: dict, axes: dict, curbs: dict, meta: dict | None = None):
        self.points, self.axes, self.curbs, self.meta = points, axes, curbs, dict(meta or {})

    def __len__(self) -> int:
        return len(self.curbs["status"])

    @property
    def points_utm(self) -> np.ndarray:
        return self.points["points_utm"]

    @property
    def curb(self) -> np.ndarray:
        return self.points["curb"]

    def groups(self) -> list[np.ndarray]:
        """Row indices of every curb's inliers, in curb order."""
        return group_rows(self.curb, len(self))

    def axis(self, i: int) -> np.ndarray:
        """Curb ``i``'s axis (its first polyline)."""
        return self.axes["utm"][(self.axes["curb"] == i) & (self.axes["piece"] == 0)]

    def axis_pieces(self, i: int) -> list[np.ndarray]:
        """All of curb ``i``'s polylines: the axis, then further pieces."""
        m = self.axes["curb"] == i
        pieces = self.axes["piece"][m]
        return [self.axes["utm"][m][pieces == k] for k in np.unique(pieces)]

    def curves(self) -> list[list[np.ndarray]]:
        """Every curb's polylines (closed axes with their first vertex repeated at the end); none
        for a curb the filter rejected whole (no points kept)."""
        out = []
        for i in range(len(self)):
            lines = self.axis_pieces(i) if self.curbs["points_kept"][i] > 0 else []
            if lines and bool(self.curbs["closed"][i]) and len(lines[0]) > 2:
                lines[0] = np.vstack([lines[0], lines[0][:1]])
            out.append(lines)
        return out

    def check_ids(self, path) -> None:
        for name, ids in (("curb", self.points["curb"]), ("axis_curb", self.axes["curb"])):
            if len(ids) and (ids.min() < 0 or ids.max() >= len(self)):
                raise self.ERROR(f"{path}: field '{name}': ids must lie in [0, {len(self)})")


COVERAGE_FILE = "coverage.npz"  # the coverage stage's artifact (curbkit.stages.coverage)


class Coverage(NamedTuple):
    """A drive's coverage (curbkit.stages.coverage): ground cells, the step seen at each, the path."""

    cells: np.ndarray  # (K, 2) int64 indices of the UTM grid: floor(utm / cell_m)
    steps: np.ndarray  # (K,) float32 height range (m) of the drive's returns around each cell
    cell_m: float
    path: np.ndarray  # (M, 3) UTM positions, one per metre of travel


def load_coverage(path: str | Path) -> Coverage:
    """A coverage artifact (raises :class:`ArtifactError` naming the file when it is not one)."""
    meta = read_meta(path)
    if meta is None:
        raise ArtifactError(f"{path}: not a coverage artifact (missing or damaged); run the coverage stage again")
    try:
        with np.load(path, allow_pickle=False) as z:
            return Coverage(z["cells"], z["steps"], float(meta["cell_m"]), z["path"])
    except KeyError as e:
        raise ArtifactError(f"{path}: coverage artifact without field {e}") from None
