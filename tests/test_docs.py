"""What the notebooks, the README and docs/ say a default is, the code has: every "`field` value" or
"`field` = value" claim about a parameter of curbkit's configuration dataclasses (not a
before -> after history) is checked against that field's default."""

import dataclasses
import json
import re
from pathlib import Path

import pytest

from curbkit.algorithms.clustering import AgglomerativeParams, BirchParams, ClusterConfig, DbscanParams, OpticsParams
from curbkit.algorithms.filtering import DelaunayParams, RansacParams
from curbkit.segmentation.model import ModelConfig
from curbkit.segmentation.train import TrainConfig
from curbkit.sim.config import ErrorConfig, RenderConfig, RouteConfig, SensorConfig
from curbkit.stages.association import AssociationConfig
from curbkit.stages.filtering import FilterConfig

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = (
    DbscanParams,
    OpticsParams,
    AgglomerativeParams,
    BirchParams,
    ClusterConfig,
    DelaunayParams,
    RansacParams,
    AssociationConfig,
    FilterConfig,
    ModelConfig,
    TrainConfig,
    RouteConfig,
    SensorConfig,
    ErrorConfig,
    RenderConfig,
)
# `name` [=|:] number, unless an arrow follows (a change's history, "0.2 -> 0.05")
CLAIM = re.compile(r"`(\w+)`\s*(?:=|:)?\s*`?(-?[0-9][0-9.]*[0-9]|-?[0-9])(?![0-9.]*\s*(?:->|→))")


def _defaults() -> dict[str, set[float]]:
    out: dict[str, set[float]] = {}
    for cls in CONFIGS:
        for f in dataclasses.fields(cls):
            value = f.default if f.default is not dataclasses.MISSING else None
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                out.setdefault(f.name, set()).add(float(value))
    return out


def _texts() -> list[tuple[str, str]]:
    texts = [("README.md", (ROOT / "README.md").read_text())]
    texts += [(f"docs/{p.name}", p.read_text()) for p in sorted((ROOT / "docs").glob("*.md"))]
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(nb.read_text())["cells"]
        texts.append((nb.name, "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "markdown")))
    return texts


def _claims() -> list[tuple[str, str, float]]:
    defaults = _defaults()
    return [
        (where, m.group(1), float(m.group(2)))
        for where, text in _texts()
        for m in CLAIM.finditer(text)
        if m.group(1) in defaults
    ]


def test_the_claims_are_found():
    assert len(_claims()) >= 4  # the check reads something: keep_m, step_side_m, min_step_fit, lidar_range_m, ...


@pytest.mark.parametrize("where,name,value", _claims())
def test_a_stated_default_is_the_codes(where, name, value):
    assert value in _defaults()[name], f"{where} says `{name}` {value:g}; the code's default is {_defaults()[name]}"


NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
FAST_BY_DEFAULT = re.compile(r"^FULL = False  # True: .+", re.M)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_a_notebook_is_fast_by_default_and_says_what_it_reuses(path):
    """Its first code cell holds the FULL flag, off (the expensive variant only when asked, the comment
    says what it does); its first markdown cells say what it reads and how long each mode takes; it
    reads the main job's stage artifacts through RunLayout and writes its own below notebook_dir."""
    cells = json.loads(path.read_text())["cells"]
    code = [("".join(c["source"])) for c in cells if c["cell_type"] == "code"]
    text = "\n".join("".join(c["source"]) for c in cells[:3] if c["cell_type"] == "markdown")
    assert FAST_BY_DEFAULT.search(code[0]) or path.stem in ("05_evaluate", "06_lidar_curbs"), path.name
    if FAST_BY_DEFAULT.search(code[0]):
        assert "FULL" in text and re.search(r"\d+ (?:s|min|minutes)\b", text), path.name
    assert "TODO" not in path.read_text(), f"{path.name}: a TODO left in the notebook"
    for src in code:
        spelled = re.search(r"/ \"(?:associate|cluster)-", src)
        assert not spelled, f"{path.name}: a stage path spelled out, not RunLayout's"
        assert "run_pipeline(" not in src, f"{path.name}: main_job reads a finished run, run_pipeline rewrites it"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_every_notebook_has_a_rendered_copy_with_its_time(path):
    """docs/notebooks/<name>.html (make docs) exists for each notebook, holds its current markdown (a
    render older than the notebook's text would not) and has its time in times.json."""
    html = ROOT / "docs" / "notebooks" / f"{path.stem}.html"
    assert html.is_file(), f"{html.name} missing: run make docs"
    times = json.loads((ROOT / "docs" / "notebooks" / "times.json").read_text())
    assert times[path.stem]["seconds"] > 0
    first = next(c for c in json.loads(path.read_text())["cells"] if c["cell_type"] == "markdown")
    title = "".join(first["source"]).splitlines()[0].lstrip("# ").strip()
    rendered = html.read_text()
    assert title.split(" ")[-1] in rendered and "TODO-MEASURE" not in rendered, f"{html.name}: render is stale"
