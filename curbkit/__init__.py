"""curbkit: multi-modal curb detection and filtering (after Das et al., arXiv 2205.07096).

Layers: algorithms (``camera``, ``geometry``, ``sim.world``, ...) are pure numpy; stages
(``sim.drive.generate_drive``, ...) read and write documented artifacts; front ends are the
notebooks and ``python -m curbkit``.  Visualisation (``viz``) is a side layer over rerun.
"""

__version__ = "0.1.0"
