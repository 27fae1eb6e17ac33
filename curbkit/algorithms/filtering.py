"""Outlier removal on one curb cluster: Delaunay filtering (the medial axis) and RANSAC
polynomial fitting (paper §III-C.2, §III-C.3).

``delaunay_filter(points)``: tetrahedralize the cluster (``scipy.spatial.Delaunay``, Qhull), compute
every tetrahedron's circumscribed sphere at once (centre = Voronoi vertex, from the linear
system ``2 (p_i - p_0) . c = |p_i|^2 - |p_0|^2`` of the paper's equation 3), drop the tetrahedra
whose circumradius is large (they span gaps and outliers), join the circumcentres of kept
tetrahedra that share a face (the Voronoi subgraph), take the shortest path through it between
the curb's two ends as the medial axis (``scipy.sparse.csgraph``), and keep the points close to
it (exact point-to-segment distances).  Thresholds are relative to the data by default:

* circumradius: ``radius_factor`` times the median circumradius (``radius_m`` sets metres);
* distance to the axis: within ``keep_m`` (0.15 m, the band RANSAC keeps too, so the two
  filters differ only in the curve they fit); ``keep_m=None`` uses the data-relative
  ``median + keep_mads * 1.4826 * MAD`` of the points' distances, at least ``min_keep_m``,
  which on the wide bands of far curbs kept points 0.3-0.5 m off (precision@0.2 0.75
  against 0.92 on the default drive).

**Band test.** A cluster with fewer than ``min_inside`` (0.4) of its points within the keep
band of its axes is no curb line (on the built-in drive: 2-3 m wide blobs of candidates at
lowered crossings, where the segmentation marks the whole ramp); it is rejected whole, with a
status saying so.  On the default drive (model semantics, DBSCAN) it rejects 10 of 95 curbs
(10k of 540k points) and lowers the normalized L2 from 0.140 to 0.130 m.  ``ransac_filter`` has the
same switch, off by default (the paper's RANSAC): there its inlier fraction also fails on curbs
the polynomial cannot follow (corners, rings), so it drops 13 curbs and completeness falls from
0.73 to 0.64.

**Pieces.** One path cannot describe a cluster that branches (a curb and the corner of a side
street joined at a junction) or whose far, sparsely sampled stretch triangulates into slivers
over the radius threshold (a lidar ring crosses a far curb in a short, nearly straight run of
points); the points more than ``piece_gap_m`` from every axis so far are grouped, and the
largest group longer than ``piece_min_m`` gets an axis of its own (the same procedure on its
points, so with its own median radius), kept when at least ``piece_min_inside`` of the points
within ``piece_gap_m`` of it (less those earlier axes keep) lie within the keep band (a thin
band: a curb, not a scatter of outliers); up to ``max_pieces`` axes per cluster.

The two ends are those of the longest shortest path through the subgraph's largest connected
piece (a double sweep), so a curb turning through 90 degrees runs from leg to leg.  A closed
curb (an island ring, found by :func:`curbkit.algorithms.clustering.principal_path`) has no ends: its axis
is a loop, the shortest path from a node to the node farthest from it and back the other way
round.  Flat clouds (coplanar points) are triangulated in their plane (triangles and
circumcircles), duplicates are merged, and fewer than ``d + 2`` distinct points give a
result with ``status`` saying so and every point kept.  The shortest path cuts the inside of
bends, so each axis vertex is then moved across the axis to the median of the points within ``center_m`` of it.  Above
``max_points`` distinct points the
axis comes from a random subset of that size (every point is still scored against it), so
the cost grows about linearly.

**Step line** (since v7).  On the built-in drive the candidates are accumulated, dense and
already on the curb; a real user's are often every return in a band round the curb (road in
front, sidewalk behind, car bodies), where the medial axis runs down the band's middle and a
0.15 m band round it holds a quarter of the points, so the band test emptied every such curb
(real 2x32-beam data: 5 of 17 emptied, F1 0.398 against 0.498 for no filter).  Three changes,
one parameter set: (1) every axis vertex moves across the axis to where the heights step (the
curb's face: the best two-level least-squares split of the heights of the points within
``step_along_m`` along and ``step_search_m`` across, at least ``min_step_m`` high, explaining
``min_step_fit`` of the variance, each level at least ``step_side_m`` wide (a band of face points alone, as
the lidar detector gives, has no ground to split), car bodies above ``step_top_m`` left out), which also puts the
curve on the curb's top edge instead of the band's middle; (2) an open axis is carried on over
the points ahead of its ends (``extend_m``): a lidar's far rings cross a curb metres apart, too
sparse for the radius threshold; (3) a cluster that fails the band test but has a step along at
least ``min_step_share`` of its axis is a curb line in a wide band: the band round the step line is
kept, with a status, not emptied (blobs at lowered crossings have no step and are still rejected).
On the real-like study (``curbkit.stages.robustness.real_like_robustness``: single constructed
sweeps of 16-128 beams, straight and bent streets, 2 m bands, 29-39 % curb; 72 curbs;
``benchmarks/bench_real_like.py``) precision / recall / F1, curbs emptied, axis error: no filter
0.330 / 1.000 / 0.495; Open3D statistical 0.331 / 0.985 / 0.494; RANSAC 0.698 / 0.528 / 0.600, 0,
1.62 m; Delaunay before 0 / 0 / 0, all 72 emptied; after 0.768 / 0.660 / 0.704, 0 emptied, 1.42 m.
RANSAC's curve is now clipped to its inliers' lateral span (a degree-5 polynomial swung 133 m out
over a gap on real data).

**Density and height** (since v10).  The radius threshold is relative to the median
circumradius, so in a cluster that is dense over most of its length (a curb seen in many frames)
a stretch seen in few frames triangulates into simplices over the threshold; the Voronoi
subgraph breaks there and the bridge between its pieces is a straight chord across the bend.  The
chord kept a third of the cluster off the map: on an unseen default-drive seed those clusters
gave automatic Chamfer distances of 31-97 m^2 (mean 2.25 m^2 against a median of 0.029).  The
mesh is now built over one centroid per cell of ``mesh_voxel_m`` (0.2 m), in the cloud's principal
axes, and never wider than the band's spread across itself (:func:`_spread_across`: a thin band,
a lidar detector's face points, keeps its width in cells); every point is still scored against
the axis.  The curve's heights were the triangulation's (the mean of road, face and top, 5 cm
under the top edge the HD map records); they are now the curb top's
(:func:`curbkit.algorithms.filter_kernels.top_heights`).  With
``step_side_m`` 0.2 (was 0.3), model semantics + DBSCAN (eps 1 m), seeds 0 / 1 (the training seeds):
Chamfer mean 0.189 / 2.25 -> 0.263 / 0.339 m^2, completeness 0.876 / 0.849 -> 0.905 / 0.909,
curves' precision@0.2 0.905 / 0.887 -> 0.961 / 0.957, curves' error median 0.088 / 0.088 ->
0.050 / 0.054 m, p95 0.280 / 0.261 -> 0.155 / 0.158 m.  Real-like study: 0.787 / 0.648 / 0.709,
0 emptied, axis error 1.36 m.  Lidar-only candidates lose completeness (0.521 -> 0.395, curves'
precision 0.736 -> 0.824): their clusters are thin chains that any cell coarsens.

**A narrow road side** (since filter version 11).  On seed 4 the curves lay whole curbs 10-50 cm
behind the top edge, on the sidewalk: there the shipped segmenter's candidates hold the curb's top
and the sidewalk but only 0.1-0.2 m of road in front of the face, so no split had two levels
0.2 m wide explaining half the variance (the sidewalk's slope spreads the top level), no step was
found, and the axis stayed in the band's middle.  ``step_side_m`` 0.2 -> 0.05 and ``min_step_fit``
0.5 -> 0.4 accept that split.  Chosen on seed 0 (a training seed; {0.05, 0.5} and {0.05, 0.4} are
equal there within 2 mm), checked on seeds 4 and 5 (seed 5 generated for the check, never looked at
before), model semantics + DBSCAN, points' precision@0.2 / completeness, curves' lateral median /
p95 (ground plane): seed 0 0.925 / 0.906, 0.035 / 0.133 -> 0.928 / 0.906, 0.034 / 0.118;
seed 4 0.865 / 0.941, 0.052 / 0.201 -> 0.903 / 0.945, 0.041 / 0.143; seed 5 0.920 / 0.851,
0.039 / 0.264 -> 0.931 / 0.859, 0.033 / 0.251.  Real-like study: 0.787 / 0.648 / 0.709 ->
0.834 / 0.687 / 0.752, 0 emptied, axis error 1.36 -> 1.34 m.  On the ci drive the lidar source gains
completeness (0.385 -> 0.486) and loses curve accuracy (lateral median 0.072 -> 0.083 m), the fused
source gains completeness (0.650 -> 0.767) at a lower point precision (0.936 -> 0.877).

**A simple curve** (since filter version 12; 13 measures each loop to the crossing itself and
keeps the long way round).  Every step after the Voronoi path can fold the
axis over itself: the path's ends run into the band's corners, centring and the step line shift
vertices across the axis by up to ``step_search_m``, and at a tight bend or a noisy end two such
shifts cross; the extension adds a vertex up to ``extend_m`` ahead.  On seed 5 24 of 104 curves
crossed themselves and half of the bad curve samples within 1 m of an end (26 % of all samples
over 0.15 m off) turned more than 30 degrees from the line before.  The axis now leaves
:func:`_medial_axis` through :func:`~curbkit.geometry.polyline.remove_loops` (each loop cut out at
its crossing, the shorter way round; a ring stays one simple ring) and, when open,
:func:`~curbkit.geometry.polyline.trim_hooks` (an end stretch of at most 1 m that turns more than
60 degrees from the 2 m before it is cut; a 3 m corner turns about 40).  Seeds 0 / 4 / 5, model
semantics + DBSCAN: curves crossing themselves 16 / 9 / 24 -> 0; curves' lateral p95 0.118 /
0.143 / 0.251 -> 0.112 / 0.137 / 0.210 m (medians unchanged, 0.034 / 0.040 / 0.033); points'
precision@0.2 0.928 / 0.903 / 0.931 -> 0.929 / 0.904 / 0.932, completeness 0.906 / 0.945 / 0.859
-> 0.905 / 0.943 / 0.854.  Real-like study: 0.834 / 0.687 / 0.752 -> 0.853 / 0.682 / 0.756, 0
emptied, axis error 1.34 -> 1.36 m.  Version 13 (loop lengths to the crossing itself, the long way
round kept): p95 0.112 / 0.139 / 0.214 m, precision@0.2 0.929 / 0.903 / 0.932, completeness
0.904 / 0.944 / 0.855, still no curve crossing itself.

**Kinked ends** (version 14, ``kink_deg``): an open curve (the axis and further pieces, after the
band is drawn round the whole axis, so the kept points do not change) loses what lies beyond a
point within 2.5 m of an end where it turns by more than 30 degrees between the 1.5 m before and
the 1 m after (:func:`~curbkit.geometry.polyline.trim_kinks`; a corner of radius R turns by about
1.25 / R radians there, 9 degrees at 8 m, 24 at 3 m).  A curve bends off the curb where its
evidence runs out (a parked car's sill, a driveway ramp); ``trim_hooks`` only caught folds over
the last metre.  Measured with the association's height gate of the same day
(``python benchmarks/bench_pipeline.py``, model semantics + DBSCAN; before -> gate -> gate and
kinks): ci drive, curves' precision@0.2 0.946 -> 0.956 -> 0.969, completeness 0.785 -> 0.809,
lateral p95 0.170 -> 0.158 -> 0.147 m, the mean per-curb Chamfer 0.070 -> 0.062 m^2; default drive
seed 0, curves 0.971 -> 0.969 -> 0.972, completeness 0.914 -> 0.925 -> 0.923, lateral p95 0.112 ->
0.133 -> 0.126 m (the gate's loss: at the largest new error a far curb's sparse patches, no longer
bent off by a parked car's points, come out as one line 0.2 m off the curb between them); points'
precision@0.2 0.929 -> 0.930, completeness 0.904 -> 0.903, mean per-curb Chamfer 0.253 -> 0.246
m^2 (RANSAC 15.1 -> 22.6).  Real-like study: F1 0.756 unchanged (the same kept points), axis error 1.355 ->
1.500 m (the trimmed ends leave more of the edge farther from the axis; RANSAC 1.623).

**No chord over unseen ground** (version 15, ``max_bridge_m``).  The Voronoi subgraph's pieces were
joined by their shortest links whatever their length.  On an unseen default-drive seed (6) the
tracker had put two stretches of curb 300 m apart into one cluster (fixed in the tracker since), and
the axis joined them with a straight chord across the city: 574 m of two exported curves up to 113 m
from any curb, the curves' precision@0.2 0.795.  Links longer than ``max_bridge_m`` (10 m; the
tracker joins gaps up to 6 m) are no longer made: the pieces beyond get axes of their own (the
further pieces above).  The real-like study is unchanged (F1 0.756, axis error 1.500 m).  Seeds
0 / 4 / 5 / 6 / 7 with the tracker's fix and the curves cut to the association's range
(``python benchmarks/bench_seeds.py --seeds 0 4 5 6 7``): curves' precision@0.2 0.985 / 0.975 /
0.963 / 0.976 / 0.990, lateral p95 0.104 / 0.130 / 0.112 / 0.109 / 0.108 m.

**One crossing at a time** (version 17, ``extend_tip_m``).  Past the dense part of a curb the
extension jumped to the farthest point within ``extend_m`` (6 m) and the corridor, and placed the
vertex across from the median of every point on the way.  Where a curb right beside the car is
seen only by a sparse lidar's ring crossings a few metres apart, round a bend, that chord ran up to
0.3 m inside the curb (on the fleet cities, 11 m of one merged curb; curve samples 2-4 m from the
path were 8-15 % wrong against 2-4 % elsewhere).  Each step now goes to the nearest crossing ahead:
the points within ``extend_tip_m`` of the nearest, when there are at least 10 of them (else every
point ahead, as before).  The clusters of the 21 drives of the four fleet cities (ci seeds 0-3),
each filtered as it stands, curves within 12 m of the drive's path: precision@0.2 0.963 -> 0.969,
the length unchanged.  Stepping to any 3 points (version 16, never released) gained as much there
(0.970) but walked through the clutter of single real-like sweeps (the axis error below 1.50 ->
1.68 m); with 10, 1.53 m.  A cubic Hermite curve across every segment over 1 m instead of its chord
was tried on top and gained nothing (0.9696 -> 0.9693); it is not kept.

**A parked car's end** (version 18, ``step_body_m``). A car parked at the curb stands 0.25 m in
front of it, and its ends reach down to the sill, 0.18 m over the road: below ``step_top_m`` (0.35
m, which a 0.3 m curb's top must pass), so the step split took the car's end for the curb's top
level and moved the line onto it. On a fleet city (ci seed 5) one drive's curve ran 0.2-0.3 m in
front of a curb for 20 m behind a row of cars. The points within ``step_body_m`` (0.1 m) across of a
point over ``step_top_m`` now leave the window too: what lies under a body's higher points is the
body. Not met: a curb about 0.3 m high, whose top passes ``step_top_m`` with 2-3 cm of noise, loses
its step windows to the rule (a constructed 0.3 m curb with 3 cm of noise is rejected whole;
a ``step_body_m`` of 0 keeps it); marking only points over twice ``step_top_m``, or only those standing
over the ground on both sides, kept it but lost half of the parked cars' gain (seed 5's drive00-fwd
0.961 -> 0.940 and 0.923). The clusters of the 33 drives of the seven fleet cities (ci seeds 0-3,
5-7), each filtered as it stands, every axis sample: precision@0.2 0.9612 -> 0.9647 on average, no
drive lower, seed 5's drive00-fwd 0.890 -> 0.940 (0.2 m: 0.9646). Real-like study: 0.854 / 0.683 /
0.756 -> 0.858 / 0.684 / 0.759, axis error 1.533 -> 1.491 m.

**Islands beside the curb** (version 20, ``bridge_turn_deg``). Islands were the fleet cities'
largest error: 0.90 of their curve samples within 0.2 m of the map against 0.99 for roadside curbs,
150.8 of the 247.7 m wrong on the 29 drives of six cities. Where the tracker had put an island and
the roadside curb across the lane from it into one cluster, the Voronoi subgraph's pieces (the
island, the curb) were joined by their shortest link, straight across the lane, and the axis ran
island - lane - curb. A link over ``BRIDGE_FREE_M`` (1 m) is now made only where it runs within
``bridge_turn_deg`` (60) of both pieces' lines at its ends (the principal direction of each piece's
nodes within 1.5 m, where they spread at least twice as far along it as across: a round tip has no
line): a curb's gap runs on along the curb. The piece left out gets an axis of its own (and what
that axis leaves of its points, a narrow island's far side, may give another), and a further piece
may now be a ring (found as the main axis's ring is, returned with its first vertex again at its end
and exported ``closed``) and, like the main axis, a step line in a wide band (kept when a step is
found along ``piece_min_step_share`` (0.6) of it though fewer than ``piece_min_inside`` of the
points near it lie in the band: an island's candidates hold road and top; a scatter of outliers with
heights 0-1 m off showed steps along half of its axis). The 33 drives of the seven fleet cities,
each filtered as it stands: curve length within 0.2 m of the map 9133.7 -> 9364.9 m, beyond it 336.4
-> 277.0 m, the drives' mean precision@0.2 0.9647 -> 0.9717 (45 degrees instead of 60 gave the same
within 0.0002 in a trial run; without the far sides 9340.4 and 278.1 m). Real-like study: 0.858 /
0.684 / 0.759 -> 0.858 / 0.685 / 0.759, axis error 1.491 -> 1.394 m.

**Islands' noses** (versions 21-23). The ring test removes a corridor round the first path (half
an island, nose to nose) and looks for a path back; near a narrow island's noses the other side
lies inside that corridor, so none came back, and with the ring hint the half was closed straight
across the island. The corridor now runs round the path's middle only, a path back over one
corridor from the first round a hollow (:func:`_hollow`: a wide band bent round a corner is full
inside) closes the ring, and a gap closes only with points along it (:func:`_along`; with the hint
any gap under 0.3 of the path). The step line's shifts are median-smoothed over ``step_smooth_m``
(0.75 m; 1.5 m flattened them round a nose), and a window reaches only as far along as its
``step_window_points`` (150) nearest points, at least ``step_along_min_m`` (0.15 m), where the
points are dense. The 33 drives: 9364.8 -> 9452.4 m of curve within 0.2 m, 277.0 -> 201.5 m beyond,
mean precision@0.2 0.9717 -> 0.9792; real-like study 0.858 / 0.685 / 0.759 -> 0.896 / 0.725 /
0.798, axis error 1.394 -> 1.345 m (docs/measurements.md, "Islands' noses").

**The ends the evidence runs out at** (version 24). Two ways a drive's curve left the curb where
its points thin out. (1) The extension carried an open axis's end on over the points ahead of it,
and where the axis runs round an island and ends at its nose those points were the island's other
side, already on the axis: the end jumped across the nose (3.7 m of chord on a fleet city). The
points within ``EXTEND_FREE_M`` (0.5 m) of the axis farther than ``EXTEND_END_M`` (2 m) along it
from the end are no longer ahead (version 26 measures that from the axis's own end; 24-25 measured
the end's side from the last point's nearest vertex, so the rule held only where that point lay
near the end: a review found it). (2) Beyond the last height step found, every vertex took that
step's shift; one stray step there put a curb seen only by a lidar's far rings 0.3-0.5 m off for
5 m. They now take the smaller of that step's shift and the median of the steps within
``step_smooth_m`` of it (none where the two disagree in direction). The 33 drives, every axis
counted, with version 24's rule: 9452.4 -> 9469.6 m of curve within 0.2 m, 201.5 -> 191.6 m beyond,
mean precision@0.2 0.9792 -> 0.9802 (versions 24-26 together, counting the curves the filter keeps:
below); real-like study 0.896 / 0.725 / 0.798 -> 0.894 / 0.725 / 0.798, axis error 1.345 m both. Tried and
dropped: a cubic Hermite curve for the bridges and a ring's closing gap, tangent to the line 0.5-2.5
m back from the gap (3-4 m more within 0.2 m, under 1 m less beyond; through a sparse stretch it
bent between single points: a hinted ring with 1 % of its points over 4.5 m fell from 1.00 to 0.88
within 0.2 m); the median of the last 7-9 steps found instead of those within ``step_smooth_m``
(185.1 m beyond, but real-like F1 0.796 and axis error 1.352 m).

**Dense outliers** (version 25). The mesh over one centroid per cell weighs a cell of scattered
outliers as much as one of the curb, so where the outliers' cells outnumber the curb's (a 40 m
constructed curb with 30 % of its 30,000 points scattered 1.5 m either side) their mesh may show no
band and the curb was rejected whole. A cluster the cells' mesh rejects as no thin band is now
triangulated again over every point (up to ``max_points``), and kept when that mesh finds its band
(status says so). The 33 drives, counting the curves of the clusters the filter keeps (as
exported), versions 23 -> 26: 9433.3 -> 9464.5 m within 0.2 m, 178.3 -> 168.6 m beyond, mean
precision@0.2 0.9814 -> 0.9824 (without the second mesh 9445.7 / 167.4 m); real-like study 0.896 /
0.725 / 0.798 -> 0.894 / 0.725 / 0.798. Not taken: trying every point too wherever the cells' mesh
keeps under half of the points, keeping the mesh that keeps more (drives 9503.7 / 159.3 m, but
real-like F1 0.798 -> 0.789: in clutter the mesh that keeps more keeps clutter). Still lost or cut:
the same curb at 3,000 points with 20-30 % outliers (both meshes), and at 10,000-100,000 the cells'
mesh keeps 0.54-0.67 of it in some draws where every point would keep 0.99. The second mesh costs
a rejected cluster about three times its first (a uniform scatter of 20,000 points: 0.72 s against
0.21 s); on the drives the filtering took 22.4 -> 23.8 s.

**An island cut by its cluster's edge** (version 27). Where a clustering cuts an island in two,
one cluster's path runs round a nose and its ends, the island's two sides, run on side by side a
few metres apart; a gap that short closed the ring across the island (a fleet city's merged map
took that 2.3 m chord from one drive). Without the ring hint a gap now closes only where both ends
head across it, each end's last metre within ``GAP_HEADING_DEG`` (60 degrees) of the chord, as the
ends of a ring seen with a gap do. The 33 drives (the curves of the clusters kept): 9464.5 ->
9465.7 m within 0.2 m, 168.6 -> 164.1 m beyond, mean precision@0.2 0.9824 -> 0.9829; real-like study
unchanged (0.894 / 0.725 / 0.798, axis error 1.345 m). Never closing such gaps without the hint:
9459.2 / 163.5 m.

``ransac_filter(points)``: in the cluster's principal-axis frame, ``sklearn``'s
``RANSACRegressor`` fits the lateral offset as a polynomial of the along-axis coordinate, the
degree (1..5) chosen by a penalised criterion on the truncated residuals; inliers are the points
within ``residual_m`` metres of the curve (an absolute threshold, as in the paper).  It cannot
describe a curb that folds back on itself in that frame (an island ring, a U-turn): the notebook shows it.

Parameters are frozen dataclasses, :class:`DelaunayParams` and :class:`RansacParams` (every field
named above; ``delaunay_filter(points, DelaunayParams(keep_m=0.2))``), None for the defaults;
:data:`FILTERS` maps a filter's name to its function and its parameters' class.  The ring hint
``closed`` of :func:`delaunay_filter` is an argument of its own: it belongs to one curb, not to
the filter's configuration.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
from scipy.ndimage import median_filter, uniform_filter1d
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import Delaunay, QhullError, cKDTree

from curbkit.algorithms.filter_kernels import center_shifts, step_split, step_windows, top_heights
from curbkit.config import ConfigError, check_ranges
from curbkit.errors import CurbkitError
from curbkit.geometry.nearest import SegmentIndex, ball_csr
from curbkit.geometry.polyline import (
    cumulative_length,
    double_sweep,
    inside_polygon,
    pca_frame,
    polyline_length,
    remove_loops,
    segment_lengths,
    shortest_path,
    trim_hooks,
    trim_kinks,
    unique_rows,
    voxel_grid,
)

#: bumped whenever the filters' results change, so stages computed with an older version rerun
ALGORITHM_VERSION = 27

__all__ = [
    "ALGORITHM_VERSION",
    "FilterResult",
    "DelaunayParams",
    "RansacParams",
    "FilterMethod",
    "delaunay_filter",
    "ransac_filter",
    "circumspheres",
    "polyline_distance",
    "FILTERS",
    "FilterError",
]


class FilterError(CurbkitError, ValueError):
    pass


@dataclass(frozen=True)
class DelaunayParams:
    """Parameters of :func:`delaunay_filter` (metres unless noted; see the module docstring)."""

    radius_factor: float = 3.0  # simplices with a circumradius over this times the median are dropped
    radius_m: float | None = None  # an absolute circumradius threshold instead (None: radius_factor)
    keep_mads: float = 3.0  # keep_m None: the band is median + keep_mads * 1.4826 * MAD of the distances
    min_keep_m: float = 0.05  # ... and at least this wide
    keep_m: float | None = 0.15  # points within this of an axis are inliers (None: the MAD band above)
    space: str = "xy"  # xy: triangulate in the ground plane | xyz: tetrahedra (the paper's variant)
    bridge_share: float = 0.02  # subgraph pieces with at least this share of the nodes are bridged into the axis ...
    max_bridge_m: float = 10.0  # ... across gaps up to this long (pieces beyond: further axes)
    bridge_turn_deg: float = 60.0  # ... over 1 m only within this of both pieces' lines (90 or more: any)
    corridor_factor: float = 5.0  # ring test: corridor round the first path, times the radius threshold ...
    smooth: int = 9  # moving average over this many axis vertices (1: none)
    axis_step_m: float = 0.1  # axis vertices at least this far apart along it
    mesh_voxel_m: float = 0.2  # one centroid per cell this size at most, and the band's spread (0: every point)
    max_points: int = 30000  # above this many distinct points the axis comes from a random subset (count)
    center_m: float = 1.0  # axis vertices move to the median of the points within this (0: not moved)
    min_corridor_m: float = 1.0  # ... and at least this wide
    max_pieces: int = 4  # axes per cluster at most (count)
    piece_gap_m: float = 1.0  # points further than this from every axis so far may form a further piece
    piece_min_m: float = 3.0  # a further piece spans at least this
    piece_min_inside: float = 0.6  # ... and this share of the points near it lies within the keep band ...
    piece_min_step_share: float = 0.6  # ... or a height step was found along this share of it (a wide band)
    min_inside: float = 0.4  # band test: a cluster with a smaller share of its points in the band is rejected ...
    min_step_share: float = 0.3  # ... unless a height step was found along this share of its axis: band kept
    extend_m: float = 6.0  # an open axis is carried on over the points up to this ahead of its ends (0: off) ...
    extend_tip_m: float = 1.0  # ... one step at a time: to the points within this of the nearest ahead (0: all)
    step_search_m: float = 1.0  # step line: each axis vertex moves to the height step within this across (0: off)
    step_along_m: float = 0.75  # ... over the points within this along the axis ...
    step_window_points: int = 150  # ... or only as far as its this many nearest along it reach (0: all; count) ...
    step_along_min_m: float = 0.15  # ... but at least this far
    min_step_m: float = 0.04  # ... a step of at least this (m) ...
    min_step_fit: float = 0.4  # ... that explains this share of the heights' variance
    step_side_m: float = 0.05  # ... with each level at least this wide across (face points alone are no step)
    step_top_m: float = 0.35  # ... points higher than this above the window's low level are no ground (cars)
    step_body_m: float = 0.1  # ... nor those within this across of one of them: a body's lower part (0: off)
    step_smooth_m: float = 0.75  # ... the shifts and the top's heights median-smoothed over this along the axis
    top_gap_m: float = 0.05  # the curve's height: the higher side's median beyond this either side of it
    kink_deg: float = 30.0  # an open axis is cut where it turns more than this within 2.5 m of an end (0: never)

    def __post_init__(self) -> None:
        nonneg = ("center_m", "extend_m", "step_search_m", "mesh_voxel_m", "top_gap_m", "min_step_m", "piece_gap_m")
        nonneg += ("kink_deg", "extend_tip_m", "step_body_m")
        check_ranges(
            self,
            radius_factor="> 0",
            radius_m="> 0 or None",
            keep_mads="> 0",
            min_keep_m=">= 0",
            keep_m="> 0 or None",
            space="one of xy|xyz",
            bridge_share="in [0, 1]",
            max_bridge_m="> 0",
            bridge_turn_deg=">= 0",
            corridor_factor="> 0",
            smooth="> 0",
            axis_step_m="> 0",
            max_points="> 0",
            min_corridor_m=">= 0",
            max_pieces="> 0",
            piece_min_m=">= 0",
            piece_min_inside="in [0, 1]",
            piece_min_step_share="in [0, 1]",
            min_inside="in [0, 1]",
            min_step_share="in [0, 1]",
            step_along_m="> 0",
            step_window_points=">= 0",
            step_along_min_m=">= 0",
            min_step_fit="in [0, 1]",
            step_side_m=">= 0",
            step_top_m="> 0",
            step_smooth_m="> 0",
            **dict.fromkeys(nonneg, ">= 0"),
        )
        w = self.step_window_points
        if isinstance(w, bool) or not isinstance(w, (int, np.integer)) or 0 < w < 10:
            raise ConfigError(
                f"DelaunayParams.step_window_points: expected 0 (off) or a whole count of at least 10, got {w!r}"
            )


@dataclass(frozen=True)
class RansacParams:
    """Parameters of :func:`ransac_filter` (see the module docstring)."""

    degree: int | None = None  # polynomial degree; None chooses 1..max_degree per cluster
    max_degree: int = 5  # the largest degree tried
    residual_m: float = 0.15  # inliers lie within this of the curve (m), also RANSAC's threshold
    samples: int = 200  # vertices of the fitted curve (the axis)
    seed: int = 0  # random state of RANSAC and of the fitting subset
    max_trials: int = 100  # RANSAC iterations per degree
    fit_points: int = 1500  # the consensus search runs on at most this many points (all are scored)
    min_inside: float = 0.0  # band test (0: off, the paper's RANSAC): fewer inliers than this share reject the cluster

    def __post_init__(self) -> None:
        check_ranges(
            self,
            max_degree="> 0",
            residual_m="> 0",
            samples="> 1",
            max_trials="> 0",
            fit_points="> 1",
            min_inside="in [0, 1]",
        )
        if self.degree is not None and not (isinstance(self.degree, int) and 1 <= self.degree <= self.max_degree):
            raise ConfigError(
                f"config: RansacParams.degree: expected None or 1..max_degree={self.max_degree}, got {self.degree!r}"
            )


@dataclass
class FilterResult:
    """``inliers`` (N,) bool, ``axis`` (M, 3) polyline, ``closed`` loop or not, ``status`` ("ok" or
    why the input could not be filtered), method-specific ``diagnostics``, and ``pieces``: further
    axis polylines of the same cluster (Delaunay filtering of a branching curb; a ring, an island
    beside the cluster's main curb, repeats its first vertex at its end)."""

    inliers: np.ndarray
    axis: np.ndarray
    closed: bool = False
    status: str = "ok"
    diagnostics: dict = field(default_factory=dict)
    pieces: list = field(default_factory=list)  # further axis polylines (open), e.g. a branch at a junction


def circumspheres(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres and radii of the circumscribed spheres of simplices ``vertices`` (S, d+1, d), all at
    once: ``2 (p_i - p_0) . c = |p_i|^2 - |p_0|^2``, i = 1..d.  Degenerate simplices get radius inf."""
    p0 = vertices[:, :1, :]
    A = 2.0 * (vertices[:, 1:, :] - p0)
    b = (vertices[:, 1:, :] ** 2).sum(-1) - (p0**2).sum(-1)
    if A.shape[1] == 2:  # triangles: Cramer's rule, several times faster than a batched LU
        det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    else:
        det = np.linalg.det(A)
    scale = np.abs(A).max(axis=(1, 2)) ** A.shape[1] + 1e-300
    ok = np.abs(det) > 1e-12 * scale
    centres = np.full((len(vertices), vertices.shape[2]), np.nan)
    if ok.any() and A.shape[1] == 2:
        a, bb, d = A[ok], b[ok], det[ok]
        centres[ok, 0] = (bb[:, 0] * a[:, 1, 1] - a[:, 0, 1] * bb[:, 1]) / d
        centres[ok, 1] = (a[:, 0, 0] * bb[:, 1] - bb[:, 0] * a[:, 1, 0]) / d
    elif ok.any():
        centres[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    radii = np.where(ok, np.linalg.norm(centres - vertices[:, 0, :], axis=1), np.inf)
    return centres, radii


def polyline_distance(
    points: np.ndarray, line: np.ndarray, closed: bool = False, upper_bound: float = np.inf
) -> np.ndarray:
    """Exact distance from every point to a polyline (point-to-segment); inf for the points not
    nearer than ``upper_bound``."""
    line = np.asarray(line, dtype=np.float64)
    if closed and len(line) > 2 and np.linalg.norm(line[0] - line[-1]) > 0:
        line = np.vstack([line, line[:1]])
    if len(line) < 2:
        d = np.linalg.norm(points - line[:1], axis=1) if len(line) else np.full(len(points), np.inf)
        return np.where(d < upper_bound, d, np.inf)
    # cells a few segments wide: an axis's 0.1 m segments, not an HD map's
    cell = max(4 * float(np.median(segment_lengths(line))), 0.25)
    return SegmentIndex(line[:-1], line[1:], cell_m=cell).query(points, upper_bound)[0]


def _check_points(points) -> np.ndarray:
    """``points`` as an (N, 3) float64 array; FilterError for another shape or non-finite values."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise FilterError(f"points: expected an (N, 3) array, got shape {points.shape}")
    if not np.isfinite(points).all():
        raise FilterError("points: contains NaN or infinite coordinates")
    return points


def _check_params(params, cls: type):
    """``params``, or ``cls()`` for None; FilterError naming both types for parameters of another type."""
    if params is None:
        return cls()
    if not isinstance(params, cls):
        raise FilterError(f"filter parameters: expected {cls.__name__}, got {type(params).__name__}")
    return params


def _robust_keep(d: np.ndarray, keep_mads: float, min_keep: float, iterations: int = 4) -> float:
    """``median + keep_mads * 1.4826 * MAD`` of the distances, recomputed on the points inside the
    previous threshold a few times, so a large outlier fraction does not widen it."""
    sel = d
    thr = np.inf
    for _ in range(iterations):
        med = float(np.median(sel))
        mad = float(np.median(np.abs(sel - med)))
        thr = max(med + keep_mads * 1.4826 * mad, min_keep)
        inside = d[d <= thr]
        if len(inside) == len(sel) or len(inside) < 3:
            break
        sel = inside
    return thr


#: the band test's status for a cluster it rejects (a blob, not a curb line)
NO_BAND = "not a thin band"


def _band_test(inliers: np.ndarray, min_inside: float, thr: float, curve: str) -> tuple[np.ndarray, str]:
    """(inliers, "ok"), or no inliers and why when fewer than ``min_inside`` of the points lie in
    the band: a blob, not a curb line."""
    if inliers.mean() >= min_inside:
        return inliers, "ok"
    return np.zeros(len(inliers), bool), f"{NO_BAND} ({inliers.mean():.0%} within {thr:g} m of the {curve})"


def _pca_line(points: np.ndarray) -> np.ndarray:
    """The segment the points span along their principal axis."""
    c, _, vt = pca_frame(points)
    t = (points - c) @ vt[0]
    return c + np.outer([t.min(), t.max()], vt[0])


#: links between the Voronoi subgraph's pieces up to this long are made whatever their direction
BRIDGE_FREE_M = 1.0
#: a piece's line at a link's end: the principal direction of its nodes within this of the end ...
BRIDGE_LINE_M = 1.5
#: ... when their spread along it is at least this many times their spread across it
BRIDGE_LINE_ELONGATION = 2.0


def _bridged(g, pos: np.ndarray, min_share: float = 0.02, max_m: float = np.inf, turn_deg: float = 180.0):
    """The graph's larger connected pieces (at least ``min_share`` of the nodes, and the largest),
    joined by their shortest links (a minimum spanning tree over the pieces): a gap in a thin
    curb's triangulation (simplices over the radius threshold) does not cut its axis short.  Links
    longer than ``max_m`` are not made: pieces reached only across one are left out, and the
    points there get an axis of their own (the further pieces of :func:`_axes`) instead of a
    straight chord over ground no sensor saw.  Nor are links over ``BRIDGE_FREE_M`` that leave
    either piece's line by more than ``turn_deg`` (its nodes within ``BRIDGE_LINE_M`` of the
    link's end, their principal direction): a curb's gap runs on along the curb, a link from an
    island's side across the lane to the roadside curb beyond does not.
    Returns the graph with the bridges and the nodes of the joined pieces."""
    ncomp, comp = connected_components(g, directed=False)
    sizes = np.bincount(comp)
    big = np.flatnonzero((sizes >= max(3, min_share * len(comp))) | (sizes == sizes.max()))
    nodes = np.flatnonzero(np.isin(comp, big))
    if len(big) == 1:
        return g, nodes
    trees = {c: cKDTree(pos[comp == c]) for c in big}
    members = {c: np.flatnonzero(comp == c) for c in big}
    k = len(big)
    dist = np.zeros((k, k))
    link = {}
    for i in range(k):
        for j in range(i + 1, k):
            d, idx = trees[big[j]].query(pos[members[big[i]]])
            a = int(np.argmin(d))
            na, nb = int(members[big[i]][a]), int(members[big[j]][idx[a]])
            w = float(d[a]) + 1e-9
            if w > BRIDGE_FREE_M and turn_deg < 90 and not _continues(pos, members, big[i], big[j], na, nb, turn_deg):
                continue  # across the pieces' lines: no link (0 in the dense matrix is none)
            dist[i, j] = w
            link[i, j] = (na, nb, w)
    mst = minimum_spanning_tree(dist).tocoo()
    short = mst.data <= max_m
    tree = coo_matrix((mst.data[short], (mst.row[short], mst.col[short])), shape=(k, k))
    group = connected_components(tree, directed=False)[1]
    joined = group == group[np.argmax(sizes[big])]  # the pieces joined to the largest
    nodes = np.flatnonzero(np.isin(comp, big[joined]))
    rows, cols, vals = [], [], []
    for i, j in zip(tree.row, tree.col):
        if joined[i]:
            a, b, w = link[min(i, j), max(i, j)]
            rows += [a]
            cols += [b]
            vals += [w]
    bridges = coo_matrix((vals, (rows, cols)), shape=g.shape)
    return (g + bridges).tocsr(), nodes


def _continues(pos: np.ndarray, members: dict, ci: int, cj: int, a: int, b: int, turn_deg: float) -> bool:
    """Whether the link from node ``a`` (of piece ``ci``) to ``b`` (of ``cj``) runs within
    ``turn_deg`` of both pieces' lines there (a piece whose nodes near the end are too few, or not
    at least ``BRIDGE_LINE_ELONGATION`` times as spread along their principal direction as across
    it, has no line there and does not object: a round tip, a blob)."""
    u = pos[b, :2] - pos[a, :2]
    u = u / max(float(np.linalg.norm(u)), 1e-12)
    cos_max = np.cos(np.radians(turn_deg))
    for c, end in ((ci, a), (cj, b)):
        xy = pos[members[c], :2]
        near = xy[np.linalg.norm(xy - pos[end, :2], axis=1) <= BRIDGE_LINE_M]
        if len(near) < 3:
            continue
        q = near - near.mean(0)
        var, vec = np.linalg.eigh(q.T @ q)
        if var[1] < BRIDGE_LINE_ELONGATION**2 * max(var[0], 0.0):
            continue
        if abs(float(u @ vec[:, -1])) < cos_max:
            return False
    return True


def _center(axis: np.ndarray, points: np.ndarray, radius: float, closed: bool, iterations: int = 2) -> np.ndarray:
    """Shift every axis vertex across the axis to the median lateral offset of the points within
    ``radius`` of it and ``radius / 4`` of the line across the axis there (xy), smoothed along it."""
    axis = axis.copy()
    if len(axis) < 3:
        return axis
    xy = np.ascontiguousarray(points[:, :2])
    for _ in range(iterations):
        t = np.gradient(axis[:, :2], axis=0)
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
        nrm = np.column_stack([-t[:, 1], t[:, 0]])
        indptr, indices = ball_csr(axis[:, :2], xy, radius)
        # a thin slab across the axis: no bias at bends or ends
        shift = center_shifts(np.ascontiguousarray(axis[:, :2]), t, nrm, xy, indptr, indices, radius)
        k = max(3, int(round(radius / max(np.median(segment_lengths(axis[:, :2])), 1e-3))))
        shift = uniform_filter1d(shift, k, mode="wrap" if closed else "nearest")
        axis[:, :2] += nrm * shift[:, None]
    return axis


def _agreed(a: float, b: float) -> float:
    """The smaller of two shifts where they agree in direction, else none (0)."""
    return float(np.sign(a) * min(abs(a), abs(b))) if a * b > 0 else 0.0


def _to_step(axis: np.ndarray, points: np.ndarray, closed: bool, p: DelaunayParams) -> tuple[np.ndarray, float]:
    """Move every axis vertex across the axis to the curb's face and lift it to the curb's top:
    among the points within ``step_along_m`` along and ``step_search_m`` across the axis there (and
    at most ``step_top_m`` above the lowest tenth of them, nor within ``step_body_m`` across of one
    that is higher: no car bodies), the lateral split that
    best fits the heights with two levels (least squares, one pass of prefix sums), where the two
    levels differ by at least ``min_step_m`` and explain at least ``min_step_fit`` of the heights'
    variance.  Vertices without a step take their shift from their neighbours'; those beyond the
    first or last step found (an open axis's sparse end) the smaller of that step's shift and the
    median of the steps within ``step_smooth_m`` of it, none where they disagree in direction (one
    stray step at the end of the found stretch used to carry its shift over the rest: 0.3-0.5 m
    off a curb seen only by a lidar's far rings; filter version 24); shifts are
    median-smoothed over ``step_smooth_m`` along the axis (1.5 m before filter version 22: it flattened
    the shift where it changes fast, as round an island's nose).  Then each vertex's height is that of the curb's top
    (:func:`curbkit.algorithms.filter_kernels.top_heights`: the HD map records the top edge; the
    triangulation's heights mix road, face and top).  Returns the axis and the share of its
    vertices with points around them where a step was found."""
    if len(axis) < 3 or len(points) < 10:
        return axis, 0.0
    t = np.gradient(axis[:, :2], axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    nrm = np.column_stack([-t[:, 1], t[:, 0]])
    radius = float(np.hypot(p.step_search_m, p.step_along_m))
    indptr, indices = ball_csr(axis[:, :2], points[:, :2], radius)
    shift, wstart, lat, z = step_windows(
        np.ascontiguousarray(axis[:, :2]), t, nrm, np.ascontiguousarray(points), indptr, indices,
        p.step_along_m, p.step_search_m, p.step_top_m, p.step_body_m, p.min_step_m, p.min_step_fit,
        p.step_side_m, p.step_along_min_m, p.step_window_points,
    )  # fmt: skip
    windows = np.diff(wstart) > 0
    if not windows.any():
        return axis, 0.0
    found = np.isfinite(shift)
    k = np.arange(len(axis))
    mode = "wrap" if closed else "nearest"
    w = max(3, int(round(p.step_smooth_m / max(np.median(segment_lengths(axis[:, :2])), 1e-3))) | 1)
    if found.any():  # beyond the steps found, no more than those near the end agree on (not one stray shift)
        steps = shift[found]
        if closed:
            shift = np.interp(k, k[found], steps, period=len(axis))
        else:
            arc = cumulative_length(axis[:, :2])[found]
            first, last = steps[arc <= arc[0] + p.step_smooth_m], steps[arc >= arc[-1] - p.step_smooth_m]
            edges = _agreed(steps[0], float(np.median(first))), _agreed(steps[-1], float(np.median(last)))
            shift = np.interp(k, k[found], steps, left=edges[0], right=edges[1])
        shift = median_filter(shift, size=w, mode=mode)
    else:
        shift = np.zeros(len(axis))
    out = axis.copy()
    out[:, :2] += nrm * shift[:, None]
    top = top_heights(wstart, lat, z, shift, p.top_gap_m)  # the HD map records the top edge
    have = np.isfinite(top)
    out[:, 2] = median_filter(np.interp(k, k[have], top[have], period=len(axis) if closed else None), w, mode=mode)
    return out, float(found.sum() / windows.sum())


#: the extension leaves out the points within this of the axis ...
EXTEND_FREE_M = 0.5
#: ... farther than this along it from the end being carried on
EXTEND_END_M = 2.0


def _extend(axis: np.ndarray, points: np.ndarray, p: DelaunayParams) -> np.ndarray:
    """The axis carried on beyond both ends over the points ahead of it: from each end, the points up
    to ``extend_m`` ahead along the end's direction and within ``step_search_m`` of its line
    (less those ``step_top_m`` above the lowest tenth: car bodies) give the next vertex (where
    their heights step, as :func:`_to_step` finds it, else their median position across the
    line; at their farthest reach along it), until no point lies ahead.  The points are those
    within ``extend_tip_m`` of the nearest ahead when they are at least 10 (a crossing), else every
    point ahead (``extend_tip_m`` 0: always every point, as filter version 15 did, which jumped to
    the farthest reach: on a bend that chord cuts inside, and the nearer points' offsets pulled the
    far vertex in further).  A lidar's far rings cross a curb metres apart, too sparse for the
    triangulation's radius threshold, but each crossing still marks where the curb runs.  Points the
    axis already runs along (within ``EXTEND_FREE_M`` of it, farther than ``EXTEND_END_M`` along it
    from the end) are not ahead: an axis round an island that ends at its nose is not carried
    across to the island's other side."""
    if len(axis) < 2:
        return axis
    reach_m, corridor_m, top_m = p.extend_m, p.step_search_m, p.step_top_m
    min_step, min_fit = p.min_step_m, p.min_step_fit
    xy, z = points[:, :2], points[:, 2]
    # points the axis runs along away from an end (an island's other side, ahead of an end at its
    # nose) are no new curb to carry the end on over
    d_axis, at = cKDTree(axis[:, :2]).query(xy)
    s_axis = cumulative_length(axis[:, :2])
    arc = s_axis[at]  # each point's nearest vertex, along the axis
    along = d_axis <= EXTEND_FREE_M
    ends = []
    for line, from_end in ((axis[::-1], arc), (axis, s_axis[-1] - arc)):  # grow the start (reversed), then the end
        free = ~(along & (from_end > EXTEND_END_M))
        grown = []
        tail = line[:, :2]
        for _ in range(200):
            k = np.searchsorted(cumulative_length(tail[::-1]), 2.0)  # the last ~2 m give the direction
            tip, back = tail[-1], tail[-1 - min(max(k, 1), len(tail) - 1)]
            t = tip - back
            if np.linalg.norm(t) < 1e-6:
                break
            t /= np.linalg.norm(t)
            rel = xy - tip
            a, lat = rel @ t, rel @ np.array([-t[1], t[0]])
            ahead = free & (a > 0.05) & (a <= reach_m) & (np.abs(lat) <= corridor_m)
            if ahead.sum() < 3:
                break
            ahead &= z - np.quantile(z[ahead], 0.1) <= top_m  # no car bodies
            if p.extend_tip_m > 0:  # to the nearest points ahead: a long chord cuts inside a bend
                near = ahead & (a <= a[ahead].min() + p.extend_tip_m)
                ahead = near if near.sum() >= 10 else ahead
            step = float(a[ahead].max())
            across = step_split(lat[ahead], z[ahead], min_step, min_fit, p.step_side_m) if ahead.sum() >= 10 else np.nan
            across = float(np.median(lat[ahead])) if not np.isfinite(across) else across
            nxt = tip + t * step + np.array([-t[1], t[0]]) * across
            grown.append([*nxt, float(np.median(z[ahead]))])
            tail = np.vstack([tail, nxt])
        ends.append(np.asarray(grown).reshape(-1, 3))
    return np.vstack([ends[0][::-1], axis, ends[1]])


#: without the ring hint, a ring's gap closes only where both ends head across it, each end's last
#: metre within this of the chord (degrees)
GAP_HEADING_DEG = 60.0


def _gap_closes(path_xy: np.ndarray, max_gap_m: float = 3.0, ratio: float = 0.15, heading_deg: float = 180.0) -> bool:
    """A path whose ends come back near each other (a ring seen with a gap); with ``heading_deg``
    under 180, only where both ends, over their last metre, head across the gap within that of the
    chord: the ends of a ring seen with a small gap turn towards each other, the two sides of an
    island that a cluster's edge cuts run on side by side, and the chord across them is no curb
    (filter version 27)."""
    gap = float(np.linalg.norm(path_xy[0] - path_xy[-1]))
    if gap > max_gap_m or gap > ratio * polyline_length(path_xy):
        return False
    chord = path_xy[0, :2] - path_xy[-1, :2]  # from the end across the gap to the start
    if heading_deg >= 180.0 or np.linalg.norm(chord) < 1e-9 or len(path_xy) < 3:
        return True
    chord = chord / np.linalg.norm(chord)
    arc = cumulative_length(path_xy[:, :2])
    cos_min = np.cos(np.radians(heading_deg))
    # the vertices a metre in from either end (the nearest at or beyond 1 m), alike for both ends
    back = int(np.clip(np.searchsorted(arc, arc[-1] - 1.0, side="right") - 1, 0, len(arc) - 2))
    fore = int(np.clip(np.searchsorted(arc, 1.0), 1, len(arc) - 1))
    for tip, inner, heading in (
        (path_xy[-1, :2], path_xy[back, :2], chord),
        (path_xy[0, :2], path_xy[fore, :2], -chord),
    ):
        t = tip - inner  # the end's heading over its last metre
        if float(t @ heading) < cos_min * max(float(np.linalg.norm(t)), 1e-12):
            return False
    return True


def _resample_index(line: np.ndarray, step: float) -> np.ndarray:
    """Indices of polyline vertices at least ``step`` apart along it (first and last kept)."""
    if len(line) < 3 or step <= 0:
        return np.arange(len(line))
    s = cumulative_length(line)
    idx = np.unique(np.searchsorted(s, np.arange(0.0, s[-1], step)))
    return np.unique(np.append(idx, len(line) - 1))


def _dims(space: str) -> slice:
    """The coordinates distances to the axis are measured in: xy, or all three."""
    return slice(0, 2) if space == "xy" else slice(0, 3)


def delaunay_filter(
    points: np.ndarray, params: DelaunayParams | None = None, *, closed: bool | None = None
) -> FilterResult:
    """Delaunay filtering of one curb cluster (see the module docstring); ``params`` None: the
    defaults.  ``closed``, the ring hint: None decides from the Voronoi subgraph (a second path
    round the other side, or ends that meet); True is a hint (a ring found by the clustering
    stage), False never closes the axis.  Up to ``max_pieces`` axes per cluster; a cluster the
    mesh over ``mesh_voxel_m`` cells finds no thin band in is tried over every point (version 25)."""
    p = _check_params(params, DelaunayParams)
    points = _check_points(points)
    r = _delaunay(points, p, closed)
    if p.mesh_voxel_m > 0 and not r.inliers.any() and r.status.startswith(NO_BAND):
        # the cells' centroids weigh a cell of dense outliers as much as one of the curb: where
        # the outliers' cells outnumber the curb's, their mesh may show no band where every point does
        raw = _delaunay(points, replace(p, mesh_voxel_m=0.0), closed)
        if raw.inliers.any():
            return replace(raw, status=f"{raw.status} (every point triangulated; the cells' mesh: {r.status})")
    return r


def _delaunay(points: np.ndarray, p: DelaunayParams, closed: bool | None) -> FilterResult:
    """:func:`delaunay_filter` on checked points and parameters, one mesh."""
    n = len(points)
    centre = points.mean(0) if n else np.zeros(3)
    local = points - centre  # UTM-sized coordinates would cost Qhull its precision
    uniq, inv, _ = unique_rows(np.round(local, 6))
    axis_local, is_closed, status, diag = _medial_axis(uniq, closed, p)
    if axis_local is None:
        return FilterResult(
            np.ones(n, bool), _pca_line(points) if n >= 2 else points.copy(), status=status, diagnostics=diag
        )
    dims = _dims(p.space)
    d_uniq = polyline_distance(uniq[:, dims], axis_local[:, dims], closed=is_closed)
    keep_thr = p.keep_m if p.keep_m is not None else _robust_keep(d_uniq[inv], p.keep_mads, p.min_keep_m)
    pieces, loops, d_uniq = _pieces(uniq, axis_local, d_uniq, keep_thr, p)
    inliers, status = _band_test(d_uniq[inv] <= keep_thr, p.min_inside, keep_thr, "axis")
    if not inliers.any() and diag.get("step_share", 0.0) >= p.min_step_share:  # a curb line in a wide band
        inliers = d_uniq[inv] <= keep_thr
        status = f"wide band: kept the {inliers.mean():.0%} within {keep_thr:g} m of the step line"
    # the curves lose their kinked ends; the band above came from the whole axis (the points there
    # may well be curb, the line through them is not sure)
    curves = [
        pc if (k == 0 and is_closed) or loops[k] or p.kink_deg <= 0 else trim_kinks(pc, max_turn_deg=p.kink_deg)
        for k, pc in enumerate(pieces)
    ]
    diag.update(
        {
            "keep_threshold": keep_thr,
            "distances": d_uniq[inv],
            "centre": centre,
            "coords_origin": centre + diag["coords_offset"],
            "pieces": [pc + centre for pc in curves],
        }
    )
    pieces = curves
    return FilterResult(
        inliers,
        pieces[0] + centre,
        closed=bool(is_closed),
        diagnostics=diag,
        pieces=[pc + centre for pc in pieces[1:]],
        status=status,
    )


def _pieces(
    uniq: np.ndarray, axis: np.ndarray, d_uniq: np.ndarray, keep_thr: float, p: DelaunayParams
) -> tuple[list[np.ndarray], list[bool], np.ndarray]:
    """The axis and further axes of the parts it does not reach (a branch at a junction, a far
    stretch the first triangulation left out, an island beside a roadside curb), each a thin band
    or a step line in a wide one (a step along ``piece_min_step_share`` of it), a ring closed by its
    first vertex again; whether each further one is a ring (the first: False, the caller knows);
    and each point's distance to them."""
    dims = _dims(p.space)
    pieces, loops = [axis], [False]
    tried = np.zeros(len(uniq), bool)
    for _ in range(p.max_pieces - 1):
        rest = np.flatnonzero((d_uniq > p.piece_gap_m) & ~tried)
        if len(rest) < 30:
            break
        group = rest[_largest_group(uniq[rest, :2], p.piece_gap_m)]
        tried[group] = True
        if np.ptp(uniq[group, :2], axis=0).max() < p.piece_min_m:
            continue
        ax, loop, _, diag = _medial_axis(uniq[group], None, p)
        if ax is None:
            continue
        # beyond the gap and the keep band a piece changes nothing: what it keeps, what further pieces
        # may form (the diagnostics' distances there are the other axes')
        bound = np.nextafter(max(p.piece_gap_m, keep_thr), np.inf)
        d_piece = polyline_distance(uniq[:, dims], ax[:, dims], closed=loop, upper_bound=bound)
        near = (d_piece <= p.piece_gap_m) & (d_uniq > keep_thr)  # its neighbourhood, less what earlier axes keep
        thin = near.any() and np.mean(d_piece[near] <= keep_thr) >= p.piece_min_inside
        if not thin and diag.get("step_share", 0.0) < p.piece_min_step_share:
            continue  # a scatter of outliers, not a curb (nor a curb line in a wide band)
        loop = loop and len(ax) > 2
        pieces.append(np.vstack([ax, ax[:1]]) if loop else ax)  # a ring: its first vertex again
        loops.append(loop)
        d_uniq = np.minimum(d_uniq, d_piece)
        tried[group[d_uniq[group] > p.piece_gap_m]] = False  # what it leaves (an island's far side) may be one
    return pieces, loops, d_uniq


def _largest_group(xy: np.ndarray, link_m: float) -> np.ndarray:
    """Indices of the largest group of points chained by links of at most ``link_m`` (on 0.25 m
    voxel centroids, so the cost stays low on dense clouds)."""
    cent, cell, counts = voxel_grid(xy, 0.25, relative=False)
    pairs = cKDTree(cent).query_pairs(link_m, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(cent), len(cent)))
    _, comp = connected_components(g, directed=False)
    weight = np.bincount(comp, weights=counts)
    return np.flatnonzero(comp[cell] == int(np.argmax(weight)))


# ----------------------------------------------------------------------------- the medial axis
class _NoAxis(Exception):
    """A step of :func:`_medial_axis` found no axis: ``status`` says why, ``diagnostics`` what it had."""

    def __init__(self, status: str, diagnostics: dict | None = None) -> None:
        super().__init__(status)
        self.status, self.diagnostics = status, diagnostics or {}


@dataclass
class _Mesh:
    """The triangulation of (a sample of) one cluster's distinct points and its kept simplices."""

    space: str  # DelaunayParams.space
    dim: int  # 2: triangles (in the ground plane, or the cloud's plane), 3: tetrahedra
    plane: np.ndarray  # (3, 3) principal axes as rows (identity for space xy)
    sample: np.ndarray  # the points triangulated (local coordinates)
    coords: np.ndarray  # their coordinates in the triangulation (S, dim)
    simplices: np.ndarray
    neighbors: np.ndarray
    cc: np.ndarray  # circumcentres
    radii: np.ndarray  # circumradii (inf: degenerate)
    thr: float  # the radius threshold
    keep: np.ndarray  # simplices under it (mask)
    kept: np.ndarray  # ... and their indices


@dataclass
class _Graph:
    """The Voronoi subgraph's joined pieces: ``nodes`` (indices into the mesh's ``kept``), their
    graph ``sub`` (bridges included), circumcentres ``pos``, and the face-sharing ``edges`` (simplices)."""

    nodes: np.ndarray
    sub: object
    pos: np.ndarray
    edges: np.ndarray


def _medial_axis(uniq: np.ndarray, closed: bool | None, p: DelaunayParams):
    """The medial axis of distinct points ``uniq`` (local coordinates): (axis, closed, status,
    diagnostics); axis None when the points cannot give one (status says why)."""
    try:
        mesh = _mesh(uniq, p)
        graph = _voronoi_graph(mesh, p.bridge_share, p.max_bridge_m, p.bridge_turn_deg)
    except _NoAxis as e:
        return None, False, e.status, e.diagnostics
    corridor = max(p.corridor_factor * mesh.thr, p.min_corridor_m)  # wider than a kerb's double strand
    path, loop = _close_ring(graph, double_sweep(graph.sub)[0], closed, corridor, mesh.coords)
    axis = _axis_polyline(mesh, graph, path, loop, p)
    if p.center_m > 0:  # the shortest path cuts the inside of bends: move it to the band's middle
        axis = _center(axis, uniq, p.center_m, loop)
    if not loop and p.extend_m > 0:  # sparse far stretches the radius threshold left out
        axis = _extend(axis, uniq, p)
    diag = _diagnostics(mesh, graph)
    diag["step_share"] = 0.0
    if p.step_search_m > 0:  # then to the curb's face, where the height steps
        axis, diag["step_share"] = _to_step(axis, uniq, loop, p)
    axis = remove_loops(axis, closed=loop)  # shifts across a tight bend fold the line over itself
    if not loop:
        axis = trim_hooks(axis)
    return axis, loop, "ok", diag


def _plane(uniq: np.ndarray, space: str) -> tuple[int, np.ndarray]:
    """(2 or 3, principal axes) of the triangulation: tetrahedra for ``xyz`` clouds that are not
    flat, else triangles (flat clouds in their plane); _NoAxis for collinear or too few points."""
    if len(uniq) >= 3:
        _, sv, vt = pca_frame(uniq)
    else:
        sv, vt = np.zeros(3), np.eye(3)
    dim = 3 if space == "xyz" and len(uniq) >= 5 and sv[2] > 1e-6 * max(sv[0], 1e-12) else 2
    if dim == 2 and len(uniq) >= 4 and sv[1] <= 1e-6 * max(sv[0], 1e-12):
        raise _NoAxis("collinear")
    if len(uniq) < dim + 2:
        raise _NoAxis("too_few_points")
    return dim, (np.eye(3) if space == "xy" else vt)


def _mesh(uniq: np.ndarray, p: DelaunayParams) -> _Mesh:
    """Triangulate the points (a random subset above ``max_points``; the axis comes from it, every
    point is still scored against it) and keep the simplices under the radius threshold."""
    cell_m = min(p.mesh_voxel_m, _spread_across(uniq[:, :2])) if p.mesh_voxel_m > 0 else 0.0
    if cell_m > 0:  # one point per cell: the radius threshold no longer follows the density
        _, cell, counts = voxel_grid(_principal_coords(uniq[:, _dims(p.space)]), cell_m)
        uniq = np.column_stack([np.bincount(cell, weights=uniq[:, k]) / counts for k in range(3)])
    dim, plane = _plane(uniq, p.space)
    sample = uniq
    if len(uniq) > p.max_points:
        sample = uniq[np.sort(np.random.default_rng(0).choice(len(uniq), p.max_points, replace=False))]
    if p.space == "xy":
        coords = sample[:, :2] - sample[:, :2].mean(0)
    else:
        coords = sample if dim == 3 else (sample - sample.mean(0)) @ plane[:2].T
    try:
        tri = Delaunay(coords)
    except QhullError as e:
        raise _NoAxis(f"qhull failed: {str(e).splitlines()[0]}") from None
    cc, radii = circumspheres(coords[tri.simplices])
    finite = np.isfinite(radii)
    thr = (
        p.radius_m
        if p.radius_m is not None
        else p.radius_factor * float(np.median(radii[finite]))
        if finite.any()
        else 0.0
    )
    keep = finite & (radii <= thr)
    kept = np.flatnonzero(keep)
    if len(kept) < 2:
        raise _NoAxis("no simplices under the radius threshold", {"radii": radii, "radius_threshold": thr})
    return _Mesh(p.space, dim, plane, sample, coords, tri.simplices, tri.neighbors, cc, radii, thr, keep, kept)


def _principal_coords(points: np.ndarray) -> np.ndarray:
    """The points in their principal axes, each axis signed by the skew of the coordinates along it
    (so a grid over them moves and turns with the cloud)."""
    c, _, vt = pca_frame(points)
    q = (points - c) @ vt.T
    return q * np.where(np.sum(q**3, axis=0) < 0, -1.0, 1.0)


def _spread_across(xy: np.ndarray, radius: float = 0.5, sample: int = 1000) -> float:
    """The band's spread across itself: the median, over up to ``sample`` of the points, of the
    minor standard deviation of the points within ``radius`` of each (local PCA, in the ground
    plane).  About a third of a uniform band's width; a thin band's noise."""
    pick = xy if len(xy) <= sample else xy[np.random.default_rng(0).choice(len(xy), sample, replace=False)]
    indptr, idx = ball_csr(pick, pick, radius)
    sizes = np.diff(indptr)
    ball = np.repeat(np.arange(len(pick)), sizes)
    mean = np.column_stack([np.bincount(ball, pick[idx, k], len(pick)) for k in (0, 1)]) / np.maximum(sizes, 1)[:, None]
    q = pick[idx] - mean[ball]
    a, b, c = (
        np.bincount(ball, w, len(pick)) / np.maximum(sizes, 1) for w in (q[:, 0] ** 2, q[:, 0] * q[:, 1], q[:, 1] ** 2)
    )
    minor = ((a + c) / 2 - np.hypot((a - c) / 2, b))[sizes >= 8]  # the smaller eigenvalue of each 2x2 covariance
    return float(np.sqrt(max(np.median(minor), 0.0))) if len(minor) else 0.0


def _voronoi_graph(
    mesh: _Mesh, bridge_share: float, max_bridge_m: float = np.inf, bridge_turn_deg: float = 180.0
) -> _Graph:
    """Kept simplices that share a face, joined (edges weighted by the distance of their
    circumcentres); the larger pieces bridged into one (:func:`_bridged`)."""
    kept = mesh.kept
    nb = mesh.neighbors[kept]
    src = np.repeat(kept, nb.shape[1])
    dst = nb.ravel()
    m = (dst >= 0) & mesh.keep[np.maximum(dst, 0)] & (src < dst)
    src, dst = src[m], dst[m]
    index = np.full(len(mesh.simplices), -1)
    index[kept] = np.arange(len(kept))
    w = np.linalg.norm(mesh.cc[src] - mesh.cc[dst], axis=1) + 1e-12
    g = coo_matrix((w, (index[src], index[dst])), shape=(len(kept), len(kept))).tocsr()
    g, nodes = _bridged(g, mesh.cc[kept], min_share=bridge_share, max_m=max_bridge_m, turn_deg=bridge_turn_deg)
    return _Graph(nodes, g[nodes][:, nodes], mesh.cc[kept[nodes]], np.column_stack([src, dst]))


def _close_ring(
    graph: _Graph, path: list[int], closed: bool | None, corridor: float, points: np.ndarray
) -> tuple[list[int], bool]:
    """(path, loop): a ring's path runs on round it.  With a corridor round the middle of the first
    path removed (its ends kept: near an island's nose the other side comes closer than the
    corridor), its end is still reached from its start the other way round, more than a corridor
    from the first path, round a hollow (:func:`_hollow`: a wide band of points bent round a
    corner has its inside full); or the path's ends meet across a gap along which there are
    ``points`` (the triangulated points, in the graph's coordinates; half an island has no points
    across its inside).  ``closed``: see delaunay_filter (the hint allows any gap under 0.3 of
    the path, else 3 m and 0.15)."""
    if closed is False or len(path) <= 2:
        return path, False
    pos = graph.pos
    arc = cumulative_length(pos[path, :2])
    end = min(2 * corridor, 0.25 * arc[-1])
    middle = [i for i, a in zip(path, arc) if end <= a <= arc[-1] - end] or path
    near_path = cKDTree(pos[middle]).query(pos, distance_upper_bound=corridor)[0] <= corridor
    near_ends = cKDTree(pos[[path[0], path[-1]]]).query(pos, distance_upper_bound=corridor)[0] <= corridor
    keep_idx = np.flatnonzero(~near_path | near_ends)
    t, s = (int(i) for i in np.searchsorted(keep_idx, [path[-1], path[0]]))
    back = [int(keep_idx[i]) for i in shortest_path(graph.sub[keep_idx][:, keep_idx], t, s)]
    if len(back) > 2:
        # the other half of a ring runs well outside the corridor and is about as densely
        # triangulated as the first; a detour through sparse outliers is not
        ring = path + back[1:-1]
        apart = cKDTree(pos[path]).query(pos[back])[0].max()
        loop = bool(closed) or (apart > corridor and len(back) >= 0.3 * len(path) and _hollow(pos, ring, corridor))
        return (ring if loop else path), loop
    # a ring with a gap: the path runs round it, the loop closes across the gap (with the ring hint
    # a wider one, and one longer than 3 m where there are points along it)
    if _gap_closes(pos[path], ratio=0.3 if closed else 0.15, heading_deg=180.0 if closed else GAP_HEADING_DEG):
        return path, True
    wide = bool(closed) and _gap_closes(pos[path], max_gap_m=np.inf, ratio=0.3)
    return path, wide and _along(pos[[path[-1], path[0]], :2], points[:, :2], corridor / 2)


def _hollow(pos: np.ndarray, ring: list[int], corridor: float, share: float = 0.01, sample: int = 5000) -> bool:
    """Whether at most ``share`` of the Voronoi nodes ``pos`` (up to ``sample`` of them) lie inside
    the polygon ``pos[ring]`` (even-odd) and over half a ``corridor`` from it: an island's inside
    holds none (0-0.1 % in a band of ±0.3 m), a band 4-5 m wide bent round a corner (the ring along
    both its edges) 3-8 %.  Not separable by this: islands in bands of ±1 m, whose band fills their
    noses (0-6 %); without the ring hint some of them stay open (their far side a piece)."""
    xy = pos[:, :2] if len(pos) <= sample else pos[np.random.default_rng(0).choice(len(pos), sample, replace=False), :2]
    poly = pos[ring, :2]
    inside = inside_polygon(xy, poly)
    far = cKDTree(poly).query(xy[inside], distance_upper_bound=corridor / 2)[0] > corridor / 2
    return int(far.sum()) <= share * len(xy)


def _along(chord: np.ndarray, points: np.ndarray, near_m: float, share: float = 0.9) -> bool:
    """Whether ``share`` of the segment ``chord`` (2, 2) runs within ``near_m`` of ``points``."""
    n = int(np.clip(np.linalg.norm(chord[1] - chord[0]) / 0.1, 2, 200))
    line = chord[0] + np.linspace(0.0, 1.0, n)[:, None] * (chord[1] - chord[0])
    return bool(np.mean(cKDTree(points).query(line, distance_upper_bound=near_m)[0] <= near_m) >= share)


def _axis_polyline(mesh: _Mesh, graph: _Graph, path: list[int], loop: bool, p: DelaunayParams) -> np.ndarray:
    """The path's circumcentres, smoothed (the Voronoi path zigzags across the band), resampled
    every ``axis_step_m`` and lifted to 3D: (xy) each simplex's mean corner height, else out of its plane."""
    centres = graph.pos[path]
    if p.smooth > 1 and len(centres) > p.smooth:
        centres = uniform_filter1d(centres, p.smooth, axis=0, mode="wrap" if loop else "nearest")
    keep = _resample_index(centres[:, :2], p.axis_step_m)
    centres, path = centres[keep], [path[i] for i in keep]
    if mesh.space == "xy":
        zc = mesh.sample[mesh.simplices[mesh.kept[graph.nodes[path]]], 2].mean(1)
        return np.column_stack([centres + mesh.sample[:, :2].mean(0), zc])
    return centres if mesh.dim == 3 else centres @ mesh.plane[:2] + mesh.sample.mean(0)


def _diagnostics(mesh: _Mesh, graph: _Graph) -> dict:
    """What the notebook and the recording show of one medial axis."""
    origin = np.array([*mesh.sample[:, :2].mean(0), 0.0]) if mesh.space == "xy" else np.zeros(3)
    return {
        "dim": mesh.dim,
        "simplices": mesh.simplices,
        "coords": mesh.coords,
        "radii": mesh.radii,
        "radius_threshold": mesh.thr,
        "kept": mesh.kept,
        "circumcentres": mesh.cc,
        "edges": graph.edges,
        "component_nodes": mesh.kept[graph.nodes],
        "plane": mesh.plane,
        "coords_offset": origin,
    }


# ----------------------------------------------------------------------------- RANSAC
def ransac_filter(points: np.ndarray, params: RansacParams | None = None) -> FilterResult:
    """RANSAC polynomial filtering of one curb cluster (see the module docstring); ``params``
    None: the defaults.  ``degree`` None chooses 1..``max_degree`` per cluster: the smallest of
    ``n ln(mean truncated squared residual) + k ln n`` (a BIC on residuals capped at the threshold)."""
    p = _check_params(params, RansacParams)
    points = _check_points(points)
    n = len(points)
    if n < 4:
        return FilterResult(np.ones(n, bool), _pca_line(points) if n >= 2 else points.copy(), status="too_few_points")
    centre = points.mean(0)
    q = points - centre
    _, sv, vt = pca_frame(points[:, :2], centre[:2])
    u, v = vt[0], vt[1]
    x, y = q[:, :2] @ u, q[:, :2] @ v
    if sv[0] < 1e-9:
        return FilterResult(np.ones(n, bool), points[:1].copy(), status="collinear")
    thr = float(p.residual_m)
    best = _ransac_fit(x, y, thr, p)
    if best is None:
        return FilterResult(np.ones(n, bool), _pca_line(points), status="ransac found no consensus")
    deg, curve, res = best
    inliers = res <= thr
    xs = np.linspace(x[inliers].min(), x[inliers].max(), p.samples)
    zfit = np.polyfit(x[inliers], q[inliers, 2], 1) if inliers.sum() >= 2 else np.array([0.0, 0.0])
    # the curve stays within the inliers' span: a high degree swings far out over gaps between them
    ys = np.clip(curve(xs), y[inliers].min() - thr, y[inliers].max() + thr)
    axis = np.column_stack([xs[:, None] * u + ys[:, None] * v, np.polyval(zfit, xs)]) + centre
    inliers, status = _band_test(inliers, p.min_inside, thr, "curve")
    return FilterResult(
        inliers,
        axis,
        status=status,
        diagnostics={"degree": deg, "residual_threshold": thr, "residuals": res, "frame_u": u, "frame_v": v},
    )


def _powers(x: np.ndarray, deg: int, scale: float) -> np.ndarray:
    """The columns (x / scale) ** k, k = 1..deg."""
    return np.column_stack([(x / scale) ** k for k in range(1, deg + 1)])


def _ransac_fit(x: np.ndarray, y: np.ndarray, thr: float, p: RansacParams):
    """The polynomial y(x) of the best degree: (degree, the curve as a function of x, |residual| of
    every point), or None when RANSAC finds no consensus at any degree."""
    n = len(x)
    # the consensus search runs on at most ``fit_points`` points; residuals are then taken for all
    sub = np.random.default_rng(p.seed).choice(n, p.fit_points, replace=False) if n > p.fit_points else np.arange(n)
    scale = max(float(np.abs(x).max()), 1e-9)  # powers of x / scale stay in [-1, 1]
    best = None
    for deg in [p.degree] if p.degree else range(1, p.max_degree + 1):
        if n < deg + 2:
            break
        F = _powers(x, deg, scale)
        fit = _ransac_consensus(F[sub], y[sub], thr, p.max_trials, p.seed)
        if fit is None:  # no consensus set found for this degree
            continue
        res = np.abs(y - fit[0] - F @ fit[1])
        score = n * np.log(np.mean(np.minimum(res, thr) ** 2) + 1e-12) + (deg + 1) * np.log(n)
        if best is None or score < best[0]:
            best = (score, deg, fit, res)
    if best is None:
        return None
    _, deg, (intercept, coef), res = best
    return deg, lambda xs: intercept + _powers(xs, deg, scale) @ coef, res


def _ransac_consensus(F: np.ndarray, y: np.ndarray, thr: float, max_trials: int, seed: int):
    """scikit-learn's ``RANSACRegressor(LinearRegression(), residual_threshold=thr,
    min_samples=deg + 1, max_trials, random_state=seed).fit(F, y)``, every trial at once:
    (intercept, coefficients) of the least-squares line through the best consensus set, or None.

    The same minimal sets (drawn from the same ``RandomState`` stream with scikit-learn's
    ``sample_without_replacement``), the same rule (most inliers, ties to the higher R^2 on the
    inliers, the trial budget cut as the inlier share grows, stop probability 0.99) and the same
    final fit: the loop only replays counts.  scikit-learn validates its inputs on every one of
    its 100 trials per degree, which made RANSAC the slowest filter (0.34 s a curb); here the
    trials are one batch of small solves and one (trials x points) residual matrix."""
    from sklearn.utils.random import sample_without_replacement

    n, m = len(y), F.shape[1] + 1
    if n < m:
        return None
    rs = np.random.RandomState(seed)
    idx = np.stack([sample_without_replacement(n, m, random_state=rs) for _ in range(max_trials)])
    Fs, ys = F[idx], y[idx]  # (T, m, deg), (T, m)
    Fc, yc = Fs - Fs.mean(1, keepdims=True), ys - ys.mean(1, keepdims=True)
    coef = (np.linalg.pinv(Fc) @ yc[..., None])[..., 0]  # LinearRegression: centred least squares
    intercept = ys.mean(1) - np.einsum("tk,tk->t", Fs.mean(1), coef)
    pred = intercept[:, None] + coef @ F.T
    inl = np.abs(y - pred) <= thr
    counts = inl.sum(1)
    n_best, score_best, best, budget = 1, -np.inf, -1, max_trials
    for t in range(max_trials):
        if t >= budget:
            break
        if counts[t] < n_best:
            continue
        yi, pi = y[inl[t]], pred[t, inl[t]]
        ss_tot = float(((yi - yi.mean()) ** 2).sum())
        ss_res = float(((yi - pi) ** 2).sum())
        score = 1.0 - ss_res / ss_tot if ss_tot > 0 else (1.0 if ss_res == 0 else 0.0)
        if counts[t] == n_best and score < score_best:
            continue
        n_best, score_best, best = int(counts[t]), score, t
        budget = min(budget, _dynamic_trials(n_best, n, m, 0.99))
    if best < 0:
        return None
    Fi, yi = F[inl[best]], y[inl[best]]
    c = np.linalg.lstsq(Fi - Fi.mean(0), yi - yi.mean(), rcond=None)[0]
    return float(yi.mean() - Fi.mean(0) @ c), c


def _dynamic_trials(n_inliers: int, n: int, m: int, probability: float) -> float:
    """RANSAC's trial budget for an inlier share (scikit-learn's ``_dynamic_max_trials``): enough
    trials that one minimal set of ``m`` is outlier-free with ``probability``."""
    eps = np.spacing(1)
    nom = max(eps, 1 - probability)
    denom = max(eps, 1 - (n_inliers / n) ** m)
    if nom == 1:
        return 0
    if denom == 1:
        return float("inf")
    return abs(float(np.ceil(np.log(nom) / np.log(denom))))


# ----------------------------------------------------------------------------- registry
class FilterMethod(NamedTuple):
    """One filter of :data:`FILTERS`: its function and its parameters' dataclass."""

    function: Callable[..., FilterResult]
    params: type


#: name (a config's ``method`` string) -> (function, params class)
FILTERS = {
    "delaunay": FilterMethod(delaunay_filter, DelaunayParams),
    "ransac": FilterMethod(ransac_filter, RansacParams),
}
