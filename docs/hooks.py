"""mkdocs hook: the committed figures of results/figures become pages' files under figures/.

The figures stay where the pipeline writes them (`make dataset`, `make train`, `make ocp`,
`make robustness`); this hook adds each one to the site as ``figures/NAME``, so a page links
``figures/fig6_prediction.png`` and ``mkdocs build --strict`` checks the link like any other.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File

FIGURES = Path(__file__).resolve().parent.parent / "results" / "figures"
SUFFIXES = (".png", ".gif")


def on_files(files, config):
    for path in sorted(FIGURES.iterdir()) if FIGURES.is_dir() else ():
        if path.suffix in SUFFIXES and files.get_file_from_path(f"figures/{path.name}") is None:
            files.append(File.generated(config, f"figures/{path.name}", abs_src_path=str(path)))
    return files
