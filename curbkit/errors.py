"""The root of curbkit's user-facing errors.

Every problem a user can fix (a config value, a rig field, a bag, a map, a checkpoint, an artifact)
raises a subclass of :class:`CurbkitError` whose message names the file, the field, what was
expected and what was found; the CLI catches the root and exits 2 with the message (``-v`` shows
the traceback). The subclasses keep their older bases (``ValueError``, ``RuntimeError``) so code
that caught those still does:

| area | error |
|---|---|
| config | ``curbkit.config.ConfigError`` |
| rig / calibration | ``curbkit.io.rig.CalibrationError``, ``curbkit.camera.CameraModelError`` |
| drive / bag / dataset | ``curbkit.io.drive.DriveError``, ``curbkit.io.bag.BagError``, ``curbkit.io.av2.AV2Error`` |
| map | ``curbkit.io.hdmap.HDMapError`` |
| checkpoint | ``curbkit.segmentation.SegmenterError`` |
| artifacts | ``curbkit.io.artifacts.ArtifactError`` (candidates, clusters, filtered curbs) |
| algorithms | ``ClusteringError``, ``FilterError`` (parameters) |
"""

from __future__ import annotations

__all__ = ["CurbkitError"]


class CurbkitError(Exception):
    """A user-facing problem (module docstring)."""
