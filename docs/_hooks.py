"""MkDocs build hook: files that live outside `docs/` but belong in the site.

The executed notebook stays in `notebooks/` (the tests execute it there) and the benchmark
figures in `benchmarks/results/` (the benchmarks write them there); both are added to the
site under the same paths, so pages link them as `notebooks/...` and `benchmarks/results/...`.
"""

from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]
OUTSIDE = ["notebooks/*.ipynb", "benchmarks/results/*.png"]


@event_priority(100)  # before mkdocs-jupyter turns notebooks into pages
def on_files(files, config):
    for pattern in OUTSIDE:
        for path in sorted(ROOT.glob(pattern)):
            rel = path.relative_to(ROOT).as_posix()
            files.append(File(rel, str(ROOT), config["site_dir"], config["use_directory_urls"]))
    return files
