"""mkdocs hooks: the pages generated at build time.

- ``fmus.md``, the FMU reference, from the built FMUs' modelDescription.xml
  (``cosim.docsite.fmu_reference``). The FMUs come from ``$SOFTARM_DOCS_FMUS`` when set (a
  folder of built FMUs), else from ``fmus/`` in the checkout, built first when stale.
- the studies' figures and claims report on ``studies.md``, from a ``softarm study`` output
  folder: ``$SOFTARM_DOCS_STUDIES`` when set, else ``out/`` in the checkout when it exists.
  Without one the page says how to make them (a clean clone has none).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from mkdocs.structure.files import File

FIGURES_MARK = "<!-- study figures -->"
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


def on_files(files, config):
    from cosim.docsite.fmu_reference import reference_page
    from cosim.runtime import build

    builtin = build.fmu_scripts(build.fmu_sources()[0])
    files.append(File.generated(config, "fmus.md",
                                content=reference_page(_fmu_dir(), [s.stem for s in builtin])))
    folder = _study_dir(config)
    for figure in _figures(folder) if folder else []:
        files.append(File.generated(config, f"figures/{figure.name}", abs_src_path=str(figure)))
    return files


def on_page_markdown(markdown, page, config, files):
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
