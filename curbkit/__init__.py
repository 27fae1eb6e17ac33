"""curbkit: multi-modal curb detection and filtering (after Das et al., arXiv 2205.07096).

Layers (docs/architecture.md; enforced by the import-linter contracts in pyproject.toml):
``algorithms`` and ``geometry`` are pure functions on arrays; ``io`` reads and writes the formats
(bags, maps, rig files, the stages' artifacts); ``stages`` turn artifacts on disk into artifacts on
disk (caching, resume, progress); ``pipeline`` chains them into the main job; ``cli`` and the
notebooks are the front ends.  ``viz`` (rerun) and ``report`` observe from the side: a stage takes
an observer (:mod:`curbkit.observer`) and never imports rerun.
"""

__version__ = "0.1.0"
