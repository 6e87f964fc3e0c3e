"""The documentation against the code (no bpy): the README stays a front door that links every
page, relative links resolve, every shipped module is named in docs/development.md, and every
``bake.py`` option and job-file key is in docs/usage.md."""

import argparse
import importlib.util
import re

from helpers import ROOT

DOCS = ROOT / "docs"
README_MAX_LINES = 300
# [text](target) and ![alt](target); the target ends at whitespace or ')'
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _pages():
    return sorted(DOCS.glob("*.md"))


def _relative_links(path, anchors=False):
    """The relative link targets of a page (URLs left out): files, or with ``anchors`` (file,
    anchor) pairs, file '' for an anchor of the page itself."""
    out = []
    for target in LINK.findall(path.read_text(encoding="utf-8")):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):
            continue
        file, _, anchor = target.partition("#")
        if anchors:
            out.append((file, anchor))
        elif file:
            out.append(file)
    return out


def _anchors(path):
    """GitHub's anchors of a page's headings (outside code blocks)."""
    out, fenced = set(), False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and re.match(r"#+ ", line):
            out.add(re.sub(r"[^\w\- ]", "", line.lstrip("#").strip().lower()).replace(" ", "-"))
    return out


def shipped_modules(root=ROOT):
    """Every shipped .py file, as a path relative to ``root`` with '/' separators."""
    files = [root / "bake.py", root / "__init__.py"]
    files += sorted((root / "core").rglob("*.py")) + sorted((root / "ui").glob("*.py"))
    files += sorted((root / "operators").rglob("*.py"))
    return [f.relative_to(root).as_posix() for f in files]


def missing_modules(text, modules):
    return [m for m in modules if f"`{m}`" not in text]


def bake_options():
    """The long option strings of ``bake.py``'s parser (argparse's own --help left out)."""
    spec = importlib.util.spec_from_file_location("_dnb_docs_bake", ROOT / "bake.py")
    bake = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bake)
    parser = bake._parser()
    return [s for action in parser._actions if not isinstance(action, argparse._HelpAction)
            for s in action.option_strings if s.startswith("--")]


def job_keys():
    from displaced_normals.core.jobs import jobfile
    return list(jobfile.all_keys())


def missing_options(text, flags):
    # `--flag` or `--flag VALUE`, `--flag a|b`: the flag inside backticks, not a longer flag's prefix
    return [f for f in flags if not re.search("`" + re.escape(f) + r"(?![\w-])[^`]*`", text)]


def missing_keys(text, keys):
    return [k for k in keys if f"`{k}`" not in text]


def test_readme_is_short_and_links_every_page():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= README_MAX_LINES
    linked = set(_relative_links(ROOT / "README.md"))
    pages = ["docs/" + p.name for p in _pages()] + ["CHANGELOG.md"]
    assert len(pages) >= 8
    assert [p for p in pages if p not in linked] == []


def test_every_relative_link_resolves():
    broken = []
    for path in [ROOT / "README.md", ROOT / "CHANGELOG.md"] + _pages():
        for target in _relative_links(path):
            if not (path.parent / target).exists():
                broken.append(f"{path.relative_to(ROOT)}: {target}")
        for file, anchor in _relative_links(path, anchors=True):
            page = (path.parent / file) if file else path
            if anchor and page.suffix == ".md" and page.exists() and anchor not in _anchors(page):
                broken.append(f"{path.relative_to(ROOT)}: {file}#{anchor}")
    assert broken == []


def test_every_shipped_module_is_named_in_the_development_page():
    modules = shipped_modules()
    assert "core/pipeline.py" in modules and "operators/bridge/job.py" in modules
    text = (DOCS / "development.md").read_text(encoding="utf-8")
    assert missing_modules(text, modules) == []


def test_every_bake_option_and_job_key_is_in_the_usage_page():
    flags, keys = bake_options(), job_keys()
    assert {"--jobs", "--worker-timeout", "--samples", "--material"} <= set(flags)
    assert {"blend", "output", "margin_type", "material"} <= set(keys)
    text = (DOCS / "usage.md").read_text(encoding="utf-8")
    assert missing_options(text, flags) == []
    assert missing_keys(text, keys) == []


def test_the_checks_see_what_is_missing(tmp_path):
    """Each check fails on a page without the name it looks for."""
    assert missing_options("`--margin-type adjacent|extend`", ["--margin"]) == ["--margin"]
    assert missing_options("`--margin N` and `--margin-type T`", ["--margin", "--margin-type"]) == []
    assert missing_keys("`margin_type`", ["margin"]) == ["margin"]
    assert missing_modules("`core/seams/__init__.py`", ["core/seams/__init__.py", "core/weld.py"]) == ["core/weld.py"]
    (tmp_path / "core").mkdir()
    (tmp_path / "operators" / "bridge").mkdir(parents=True)
    (tmp_path / "ui").mkdir()
    for name in ("bake.py", "__init__.py", "core/a.py", "operators/bridge/b.py", "ui/__init__.py"):
        (tmp_path / name).write_text("")
    assert shipped_modules(tmp_path) == ["bake.py", "__init__.py", "core/a.py", "ui/__init__.py",
                                         "operators/bridge/b.py"]
    page = tmp_path / "page.md"
    page.write_text("## Headless: `bake.py`\n```\n# not a heading\n```\n"
                    "[a](missing.md) [b](page.md#x) [c](https://example.org) [d](#here)")
    assert _relative_links(page) == ["missing.md", "page.md"]
    assert _relative_links(page, anchors=True) == [("missing.md", ""), ("page.md", "x"), ("", "here")]
    assert _anchors(page) == {"headless-bakepy"}
