"""The documentation site: it builds with warnings as errors, every public name of every face
has a reference entry with a docstring, the status table is the code's, and the docstring
examples of the main entry points run."""

import doctest
import importlib
import os
import re
import subprocess
import sys
import types
from pathlib import Path

import pytest
from _refs import require

import jaxmpc

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("test_docs")

ROOT = Path(__file__).resolve().parents[1]
FACES = {
    "jaxmpc": "index",
    "jaxmpc.solvers": "solvers",
    "jaxmpc.control": "control",
    "jaxmpc.arm": "arm",
    "jaxmpc.plants": "plants",
    "jaxmpc.experiments": "experiments",
    "jaxmpc.validation": "validation",
    "jaxmpc.report": "report",
}
# The main entry points whose `Examples` run here, each with the example whose names it uses.
EXAMPLES = {
    "jaxmpc.problem.setup": None,
    "jaxmpc.solvers.qp.solve_qp": None,
    "jaxmpc.control.smooth.smooth_mpc": "jaxmpc.problem.setup",
    "jaxmpc.simulate.simulate": "jaxmpc.problem.setup",
}


def public_names(face: str) -> list[str]:
    """`__all__` of a face, or (a face without one) its names that are not private or modules."""
    module = importlib.import_module(face)
    names = getattr(module, "__all__", None)
    if names is None:
        names = [
            n
            for n, v in vars(module).items()
            if not n.startswith("_") and not isinstance(v, types.ModuleType)
        ]
    return list(names)


def resolve(path: str):
    """The object at a dotted `path`: the longest importable module prefix, then attributes."""
    parts = path.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for name in parts[i:]:
            obj = getattr(obj, name)
        return obj
    raise ImportError(path)


def directives(page: str) -> list[str]:
    """The `::: path` entries of an API page."""
    text = (ROOT / "docs" / "api" / f"{page}.md").read_text()
    return re.findall(r"^::: ([\w.]+)\s*$", text, flags=re.M)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    require("mkdocs")
    out = tmp_path_factory.mktemp("site")
    # Built from another directory with `-f`: every path in mkdocs.yml (snippets, hooks,
    # mkdocstrings) must be relative to the file, not to the working directory.
    config = str(ROOT / "mkdocs.yml")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", config, "--site-dir", str(out)],
        cwd=out.parent,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    assert "WARNING" not in proc.stderr, proc.stderr[-6000:]
    return out


def test_site_builds_strict(site):
    for page in ("index.html", "method/index.html", "notebooks/tube_validation/index.html"):
        assert (site / page).is_file(), page
    notebook = (site / "notebooks/tube_validation/index.html").read_text()
    assert notebook.count("data:image/png;base64") >= 4  # the stored figures
    assert "linear worst case vs paper radius" in notebook  # the stored verdict table
    index = (site / "index.html").read_text()
    assert "results/reaching.gif" in index and (site / "results/reaching.gif").is_file()


@pytest.fixture(scope="module")
def package():
    """The package as mkdocstrings sees it (griffe, from the source)."""
    griffe = require("griffe")
    return griffe.load("jaxmpc", search_paths=[str(ROOT)], resolve_aliases=True)


@pytest.mark.parametrize("face", list(FACES))
def test_every_public_name_has_an_entry(site, package, face):
    page = FACES[face]
    entries = directives(page)
    html = (site / "api" / ("index.html" if page == "index" else f"{page}/index.html")).read_text()
    ids = set(re.findall(r'id="([\w.]+)"', html))
    face_module = importlib.import_module(face)
    by_object = {}
    for path in entries:
        assert path in ids, f"{path}: no rendered entry in the built page"
        by_object.setdefault(id(resolve(path)), []).append(path)
    for name in public_names(face):
        obj = getattr(face_module, name)
        documented = [p for p in by_object.get(id(obj), []) if p.rsplit(".", 1)[1] == name]
        assert documented, f"{face}.{name} has no reference entry in docs/api/{page}.md"
        doc = package[documented[0].removeprefix("jaxmpc.")].docstring
        assert doc is not None and doc.value.strip(), f"{documented[0]}: empty docstring"


def test_status_table_is_the_codes():
    from jaxmpc import OCPStatus, QPStatus

    text = (ROOT / "docs" / "reliability.md").read_text()
    rows = re.findall(r"^\| `([A-Z_]+)` \| (\d) \| (`[A-Z_]+`)? \|.*\| ([^|]*) \|$", text, re.M)
    assert len(rows) == len(OCPStatus)
    for (name, code, qp_name, remedy), status in zip(rows, OCPStatus, strict=True):
        assert (name, int(code)) == (status.name, int(status))
        if int(code) in {int(s) for s in QPStatus}:
            assert qp_name.strip("`") == QPStatus(int(code)).name
        else:
            assert not qp_name
        assert remedy.strip() == status.remedy


def _run_examples(path: str, globs: dict) -> tuple[doctest.TestResults, dict]:
    tests = doctest.DocTestFinder(recurse=False).find(resolve(path), name=path, globs=globs)
    assert tests and tests[0].examples, f"{path} has no Examples"
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in tests:
        runner.run(test, clear_globs=False)
    return runner.summarize(verbose=False), tests[0].globs


@pytest.mark.parametrize("path", list(EXAMPLES))
def test_docstring_examples_run(path):
    globs = {}
    if EXAMPLES[path] is not None:
        result, globs = _run_examples(EXAMPLES[path], {})
        assert result.failed == 0, (EXAMPLES[path], result)
    result, _ = _run_examples(path, dict(globs))
    assert result.failed == 0 and result.attempted >= 2, result


def test_faces_pinned_by_test_api_are_documented():
    # The faces here are the ones tests/test_api.py pins, plus the top level and the plants.
    from test_api import FACES as PINNED

    assert set(PINNED) <= set(FACES) and "jaxmpc" in FACES
    assert len(public_names("jaxmpc")) == len(jaxmpc.__all__)
