"""The report of a study: ``report.html`` (one self-contained, offline file) and ``report.md``.

A *study* is a folder with a manifest, ``study.json``, naming the scenario, the agents and, for
each, its saved analysis, trajectories and training curve. :func:`write_report` builds both
reports from those saved results without recomputing any analysis: the figures are drawn again
from the saved grids, the interactive 3-D surfaces of L and Delta L are embedded with plotly.js
inlined (no CDN, no network), and static figures are embedded as PNG data.

The HTML comes from the Jinja2 template ``templates/report.html.j2`` with autoescaping
(:mod:`lyapunav.report.html_report`), so that agent and scenario names, which users choose, are
text in the page and never markup or script; ``report.md`` (:mod:`lyapunav.report.markdown_report`)
escapes them too. The figures are drawn by :mod:`lyapunav.report.figures`, the tables and sections
that both reports show come from :mod:`lyapunav.report.sections`, and the manifest and the saved
results are read by :mod:`lyapunav.report.study`, which keeps every path inside the study folder.

Layout of a study folder::

    study.json                   the manifest (format lyapunav-study); its sections, if any,
                                 come before the training (a sweep's table of trials)
    agents/NAME/analysis.json, analysis.npz            each agent's analysis
    agents/NAME/trajectories.npz, progress.csv         its trajectories (Figures 9, 14), training
    agents/NAME/strict/ or paper/  its grid under the other conventions (reproduce), beside it
    comparison.json, .md         the comparison (lyapunav.analysis.compare)
    figures/                     the report's figures, replaced whole by each report:
        scenario.png                 the map (Figure 6)
        training_curves.png          returns against episodes, per agent (when trained)
        stability_curves.png         the stability tracked during training (when tracked)
        comparison_sign_maps.png     Delta L sign maps of the agents, side by side
        comparison_outcome_maps.png  navigation outcome maps of the agents, side by side
        comparison_profiles.png      the horizon profiles of the agents (when analyzed with one)
        agents/NAME/*.png            each agent's figures
    report.html, report.md
"""

from __future__ import annotations

from pathlib import Path

from lyapunav.files import atomic_write, replaced_folder
from lyapunav.report.figures import write_figures
from lyapunav.report.html_report import html_page
from lyapunav.report.markdown_report import markdown_report
from lyapunav.report.study import ReportError, compare_agents, load_agents, read_sections

#: The report's figure folder in a study, replaced whole by each report.
FIGURES = "figures"


def write_report(folder: str | Path) -> tuple[Path, Path]:
    """Build ``report.html`` and ``report.md`` of a study folder from its saved results.

    The figures are drawn into a new folder that then replaces ``figures/`` whole, so that no
    figure of an earlier report stays; ``comparison.json``, ``comparison.md`` and the two reports
    are replaced file by file, atomically.
    """
    folder = Path(folder)
    agents, parameters = load_agents(folder)
    sections = read_sections(folder)
    comparison = compare_agents(agents)
    problem = f"exists and is not the report's figure folder ({FIGURES}/)"
    with replaced_folder(folder / FIGURES, lambda _: True, ReportError, problem) as drawn:
        figures = write_figures(drawn, agents)
        page = html_page(agents, comparison, figures, parameters, sections, folder)

        def link(path: Path) -> str:
            return f"{FIGURES}/{path.relative_to(drawn).as_posix()}"

        text = markdown_report(link, agents, comparison, figures, parameters, sections, folder)
    comparison.save(folder)
    return atomic_write(folder / "report.html", page), atomic_write(folder / "report.md", text)


__all__ = ["FIGURES", "write_report"]
