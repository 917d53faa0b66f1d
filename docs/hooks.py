"""mkdocs hooks: the pages generated at build time.

- ``fmus.md``, the FMU reference, from the built FMUs' modelDescription.xml
  (``cosim.docsite.fmu_reference``). The FMUs come from ``$SOFTARM_DOCS_FMUS`` when set (a
  folder of built FMUs), else from ``fmus/`` in the checkout, built first when stale.
- the studies' figures and claims report on ``studies.md``, from a ``softarm study`` output
  folder: ``$SOFTARM_DOCS_STUDIES`` when set, else ``out/`` in the checkout when it exists.
  Without one the page says how to make them (a clean clone has none).
- on ``sections.md``, the figure of the uniform-curvature rule (drawn from the model:
  ``cosim.docsite.sections_figure``) and the results of the studies for 2 and 3 sections
  from ``softarm study all --sections N`` output folders: ``$SOFTARM_DOCS_SECTIONS_<N>``
  when set, else ``out<N>/`` in the checkout when it exists.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from mkdocs.structure.files import File

FIGURES_MARK = "<!-- study figures -->"
RULE_MARK = "<!-- uniform curvature figure -->"
SECTIONS_MARK = "<!-- sections results -->"
FIGURE_KINDS = ("tracking", "path3d", "effort", "error", "backbone")


def _fmu_dir() -> Path:
    given = os.environ.get("SOFTARM_DOCS_FMUS")
    if given:
        return Path(given)
    from cosim.runtime.registry import ensure_built

    return ensure_built(Path(__file__).resolve().parents[1] / "fmus")  # the checkout's


def _study_dir(config) -> Path | None:
    given = os.environ.get("SOFTARM_DOCS_STUDIES")
    if given:
        return Path(given)
    default = Path(config["config_file_path"]).parent / "out"
    return default if (default / "metrics.csv").is_file() else None


def _figures(folder: Path) -> list[Path]:
    return [p for n in range(1, 5) for k in FIGURE_KINDS
            if (p := folder / f"study{n}_{k}.png").is_file()]


def _sections_dir(config, n: int) -> Path | None:
    given = os.environ.get(f"SOFTARM_DOCS_SECTIONS_{n}")
    if given:
        return Path(given)
    default = Path(config["config_file_path"]).parent / f"out{n}"
    return default if (default / "metrics.csv").is_file() else None


def on_files(files, config):
    from cosim.docsite.fmu_reference import reference_page
    from cosim.docsite.sections_figure import uniform_curvature_png
    from cosim.runtime import build

    files.append(File.generated(config, "figures/uniform_curvature.png",
                                content=uniform_curvature_png()))
    for n in (2, 3):
        folder = _sections_dir(config, n)
        for name in (f"study{k}_backbone.png" for k in range(1, 5)):
            if folder and (folder / name).is_file():
                files.append(File.generated(config, f"figures/{n}s_{name}",
                                            abs_src_path=str(folder / name)))

    builtin = build.fmu_scripts(build.fmu_sources()[0])
    files.append(File.generated(config, "fmus.md",
                                content=reference_page(_fmu_dir(), [s.stem for s in builtin])))
    folder = _study_dir(config)
    for figure in _figures(folder) if folder else []:
        files.append(File.generated(config, f"figures/{figure.name}", abs_src_path=str(figure)))
    return files


def on_page_markdown(markdown, page, config, files):
    if page.file.src_uri == "sections.md":
        return _sections_page(markdown, config)
    if page.file.src_uri != "studies.md":
        return markdown
    folder = _study_dir(config)
    figures = _figures(folder) if folder else []
    if not figures:
        text = ("*No study output was given to this build* (`SOFTARM_DOCS_STUDIES`, or `out/`"
                " after `softarm study all --out out`): the figures and the claims report "
                "appear here when it is.")
    else:
        text = "\n\n".join(f"![{p.stem}](figures/{p.name})" for p in figures)
        claims = folder / "claims.md"
        if claims.is_file():
            # the report's headings two levels down, under this page's section
            body = re.sub(r"^(#+) ", r"##\1 ", claims.read_text(), flags=re.M)
            text += "\n\n## The claims report of this output\n\n" + body
    return markdown.replace(FIGURES_MARK, text)


def _sections_page(markdown: str, config) -> str:
    rule = "![The uniform-curvature rule](figures/uniform_curvature.png)"
    parts = []
    for n in (2, 3):
        folder = _sections_dir(config, n)
        if folder is None:
            continue
        claims = folder / "claims.md"
        pictures = [f"![study {k}, {n} sections](figures/{n}s_study{k}_backbone.png)"
                    for k in range(1, 5) if (folder / f"study{k}_backbone.png").is_file()]
        body = re.sub(r"^(#+) ", r"##\1 ", claims.read_text(), flags=re.M) if \
            claims.is_file() else ""
        parts.append(f"### {n} sections\n\n" + "\n\n".join(pictures) + "\n\n" + body)
    results = "\n\n".join(parts) or (
        "*No output of `softarm study all --sections N` was given to this build* "
        "(`SOFTARM_DOCS_SECTIONS_2`, `SOFTARM_DOCS_SECTIONS_3`, or `out2/`, `out3/` in the "
        "checkout): the claims reports for 2 and 3 sections, with the one-section arm's "
        "numbers beside, appear here when they are. The README gives the results of the run "
        "at the release.")
    return markdown.replace(RULE_MARK, rule).replace(SECTIONS_MARK, results)
