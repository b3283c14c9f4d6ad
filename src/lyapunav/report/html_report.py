"""``report.html``: one self-contained, offline page, rendered from a Jinja2 template.

The page comes from ``templates/report.html.j2`` with autoescaping, so that agent and scenario
names, which users choose, are text in the page and never markup or script; only the plotly
surfaces (:func:`~lyapunav.report.figures.surface_html`) are marked safe. The static figures are
embedded as lossless WebP data (the PNG files stay beside the report). plotly.js is embedded
once, gzip-compressed (:func:`packed_plotlyjs`): the page unpacks it with the browser's
``DecompressionStream`` and then draws the surfaces, so that a report opens offline at a third
of plotly's size.
"""

from __future__ import annotations

import base64
import functools
import gzip
import io
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import jinja2
from markupsafe import Markup
from PIL import Image
from plotly.offline import get_plotlyjs

from lyapunav.analysis.compare import Comparison
from lyapunav.report.figures import DEFERRED, STUDY_FIGURES, surface_html
from lyapunav.report.sections import (
    beyond_sections,
    cell_text,
    parameter_rows,
    scenario_rows,
    violations_table,
)
from lyapunav.report.study import ReportAgent, StudySection

#: The format of the figures inlined in the page (lossless: the same pixels as the PNG files).
INLINE_FORMAT = "WEBP"
#: The HTML templates; autoescaping makes every value text unless marked safe.
_TEMPLATES = jinja2.Environment(
    loader=jinja2.PackageLoader("lyapunav.report", "templates"),
    autoescape=True,
    undefined=jinja2.StrictUndefined,
    trim_blocks=True,
    lstrip_blocks=True,
    keep_trailing_newline=True,
)


def html_page(
    agents: list[ReportAgent],
    comparison: Comparison,
    figures: dict[str, Path],
    parameters: dict[str, Any],
    sections: Sequence[StudySection] = (),
    folder: Path | None = None,
) -> str:
    """report.html: the template rendered with the study's tables and figures, images inlined as
    PNG data and plotly.js inlined, so that the page opens offline."""
    scenario = agents[0].analysis.scenario
    statements = comparison.statements()
    nav = [("summary", "Summary"), ("scenario", "Scenario")]
    nav += [(section.anchor, section.title) for section in sections]
    nav += [("training", "Training"), ("comparison", "Comparison")]
    nav += [(f"agent-{i}", agent.entry.name) for i, agent in enumerate(agents)]
    return _TEMPLATES.get_template("report.html.j2").render(
        scenario=scenario.name,
        plotlyjs=packed_plotlyjs(),
        nav=[*nav, ("parameters", "Parameters")],
        deferred=DEFERRED,
        summary_table=_table(*comparison.summary_table()),
        summary=comparison.summary,
        scenario_table=_table(["property", "value"], scenario_rows(scenario, folder)),
        sections=[
            {
                "anchor": section.anchor,
                "title": section.title,
                "text": section.text,
                "table": _table(list(section.header), [list(row) for row in section.rows]),
            }
            for section in sections
        ],
        figures={key: _image(path, STUDY_FIGURES[key]) for key, path in figures.items()},
        comparison_table=_table(
            ["quantity", *[row.name for row in comparison.rows]],
            [[label, *cells] for label, cells in comparison.table()],
        ),
        agents=[
            _html_agent(index, agent, statements[agent.entry.name])
            for index, agent in enumerate(agents)
        ],
        parameters=_table(["parameter", "value"], parameter_rows(parameters, comparison)),
    )


def _html_agent(index: int, agent: ReportAgent, statement: str) -> dict[str, Any]:
    """What the template shows of one agent."""
    name, result = agent.entry.name, agent.analysis
    alts = {
        "trajectories": f"trajectories of {name}",
        "trajectory_values": f"reward and L along the trajectories of {name}",
        "increment_regions": f"Delta L sign map of {name}",
        "outcomes": f"outcome map of {name}",
        "violations": f"violating starts of {name}",
    }
    figures = InlineImages(agent.figures, lambda stem: alts.get(stem, f"{stem} of {name}"))
    violations = violations_table(result)
    sections = [
        {
            "anchor": section.anchor,
            "title": section.title,
            "text": section.text,
            "table": None if section.table is None else _table(*section.table),
            "figures": [figures[stem] for stem in section.figures if stem in figures],
        }
        for section in beyond_sections(result)
    ]
    return {
        "index": index,
        "name": name,
        "stable": result.stable,
        "verdict": result.verdict,
        "statement": statement,
        "figures": figures,
        "surfaces": [
            Markup(surface_html(result, "lyapunov", f"surface-lyapunov-{index}")),
            Markup(surface_html(result, "increment", f"surface-increment-{index}")),
        ],
        "violations": None if violations is None else _table(*violations),
        "sections": sections,
    }


@functools.cache
def packed_plotlyjs() -> str:
    """plotly.js, gzip-compressed and base64-encoded: a third of its 4.8 MB, unpacked in the
    page by the browser's own ``DecompressionStream`` (no network, no other library)."""
    return base64.b64encode(gzip.compress(get_plotlyjs().encode(), 9, mtime=0)).decode("ascii")


def _image(path: Path, alt: str) -> dict[str, str]:
    """An image for the template: its alt text and the figure inlined as a data URI, in lossless
    WebP (:data:`INLINE_FORMAT`: about three quarters of the PNG's bytes, the same pixels; the
    PNG files stay beside the report for report.md and for papers)."""
    with Image.open(path) as image:
        buffer = io.BytesIO()
        image.convert("RGB").save(buffer, INLINE_FORMAT, lossless=True, method=1)
    data = base64.b64encode(buffer.getvalue()).decode("ascii")
    return {"alt": alt, "src": f"data:image/{INLINE_FORMAT.lower()};base64,{data}"}


class InlineImages(Mapping[str, dict[str, str]]):
    """Figures by stem, each inlined (:func:`_image`) when the template first shows it, so that
    the figures it does not show cost nothing."""

    def __init__(self, paths: dict[str, Path], alts: Callable[[str], str]) -> None:
        self.paths, self.alts = paths, alts
        self.inlined: dict[str, dict[str, str]] = {}

    def __getitem__(self, stem: str) -> dict[str, str]:
        if stem not in self.inlined:
            self.inlined[stem] = _image(self.paths[stem], self.alts(stem))
        return self.inlined[stem]

    def __contains__(self, stem: object) -> bool:
        return stem in self.paths

    def __iter__(self) -> Iterator[str]:
        return iter(self.paths)

    def __len__(self) -> int:
        return len(self.paths)


def _table(header: list[Any], rows: list[list[Any]]) -> dict[str, list]:
    """A table for the template: the header and the rows of formatted cells."""
    return {
        "header": [str(name) for name in header],
        "rows": [[cell_text(v) for v in r] for r in rows],
    }


__all__ = ["html_page"]
