"""Fisheye semantic segmentation (paper section III-B.1): the network, and later its training and inference."""
