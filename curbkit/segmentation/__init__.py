"""Fisheye semantic segmentation (paper section III-B.1): the network (``model``), its data
(``data``), training and evaluation (``train``) and inference (``infer``)."""

from curbkit.errors import CurbkitError


class SegmenterError(CurbkitError, RuntimeError):
    """A checkpoint that cannot be used; names the file, the tensor, expected and found."""
