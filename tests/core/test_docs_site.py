"""The documentation as a product: every page reachable from the README within two links,
links that resolve, no references to a design brief outside the repository, no machine
paths or internal labels, and a results page that is current and small.

Each rule is checked on the repository and, on a small made-up input, shown to fail when
broken (so a check that can never fail does not pass for a kept rule).
"""

from __future__ import annotations

import importlib.util
import json
import re
from collections.abc import Iterable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"```.*?```", re.S)
#: built from parts so that this file does not match itself
BRIEF = re.compile("DESIGN" + r"(\.md)?\s*§|" + "DESIGN" + r"\.md")
MACHINE_PATH = re.compile(r"(?<![\w.])/(work|root|home|tmp|Users)/|[A-Z]:\\Users\\")
LABELS = re.compile(r"\b(H[1-4]|S3(-H1)?)\b|~\s?\d+ agents|\bagents\b|kept for the record|"
                    r"\bHistory\b")
MAX_DEPTH = 2


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def doc_pages(root: Path) -> set[Path]:
    """The pages that must be reachable: docs/**/*.md, the results page, the changelog."""
    pages = set((root / "docs").rglob("*.md"))
    pages |= {p for p in (root / "benchmarks" / "RESULTS.md", root / "CHANGELOG.md")
              if p.exists()}
    return {p.resolve() for p in pages}


def links(page: Path) -> list[str]:
    """Relative link targets of a Markdown page (code blocks, URLs and anchors left out)."""
    text = FENCE.sub("", page.read_text())
    return [t.split("#")[0] for t in LINK.findall(text)
            if not re.match(r"[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def reachable(start: Path, depth: int) -> dict[Path, int]:
    """Markdown pages reachable from ``start`` and the fewest links to each."""
    seen = {start.resolve(): 0}
    frontier = [start.resolve()]
    for d in range(1, depth + 1):
        nxt = []
        for page in frontier:
            for t in links(page):
                target = (page.parent / t).resolve()
                if target.suffix == ".md" and target.exists() and target not in seen:
                    seen[target] = d
                    nxt.append(target)
        frontier = nxt
    return seen


def unreachable(root: Path, depth: int = MAX_DEPTH) -> list[str]:
    seen = reachable(root / "README.md", depth)
    return sorted(str(p.relative_to(root.resolve())) for p in doc_pages(root) - set(seen))


def broken_links(pages: Iterable[Path]) -> list[str]:
    return [f"{p.name}: {t}" for p in pages for t in links(p)
            if t and not (p.parent / t).exists()]


def matches(paths: Iterable[Path], pattern: re.Pattern) -> list[str]:
    out = []
    for p in paths:
        for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            if pattern.search(line):
                out.append(f"{p}:{n}: {line.strip()[:100]}")
    return out


def text_files(root: Path) -> list[Path]:
    """Source and documentation files of the repository (not data, images or caches)."""
    keep = {".py", ".md", ".toml", ".yaml", ".yml", ".txt", ".cfg", ".json", ".sh"}
    out = []
    for top in ("granlab", "docs", "tests", "benchmarks", "examples", "walls", ".ci"):
        for p in (root / top).rglob("*"):
            if p.is_file() and (p.suffix in keep or p.parent.name == ".ci") \
                    and "__pycache__" not in p.parts and p.resolve() != Path(__file__):
                out.append(p)
    return out + [p for p in (root / "README.md", root / "CHANGELOG.md",
                              root / "pyproject.toml", root / "setup.py") if p.exists()]


def user_pages(root: Path) -> list[Path]:
    return sorted(doc_pages(root)) + [root / "README.md"]


# -- the rules on the repository -------------------------------------------------------
def test_every_doc_page_is_reachable_from_the_readme_within_two_links():
    assert unreachable(ROOT) == [], "link these from docs/index.md (or the README)"


def test_doc_links_resolve():
    assert broken_links(user_pages(ROOT)) == []


def test_no_reference_to_the_external_design_brief():
    assert matches(text_files(ROOT), BRIEF) == []


def test_no_machine_paths_in_user_pages():
    files = user_pages(ROOT) + sorted((ROOT / "benchmarks" / "results").glob("*.json"))
    assert matches(files, MACHINE_PATH) == []


def test_no_internal_labels_or_history_in_user_pages():
    assert matches(user_pages(ROOT), LABELS) == []


def test_results_page_is_current_and_small():
    mr = _load("make_results")
    page = ROOT / "benchmarks" / "RESULTS.md"
    assert mr.problems(mr.render(), page.read_text() if page.exists() else None) == []
    assert mr.detail_problems(mr.render_details()) == []


def test_results_detail_pages_are_checked(tmp_path):
    mr = _load("make_results")
    res = _load("_results")
    folder = tmp_path / "results"
    res.write_result("demo", "Demo", "python benchmarks/bench_demo.py", [
        res.table("head", ["a"], [[1]], "first notes"), res.table("more", ["b"], [[2]])],
        data="twin (granlab-generated)", date="2026-12-20", machine_text="test machine",
        path=folder / "demo.json")
    summary = mr.render(folder)
    assert "**head**" not in summary and "docs/results/demo.md" in summary
    assert "2 table(s)" in summary
    pages = mr.render_details(folder)
    assert set(pages) == {"demo.md"} and "**more**" in pages["demo.md"]
    out = tmp_path / "pages"
    out.mkdir()
    assert any("missing" in p for p in mr.detail_problems(pages, out))
    (out / "demo.md").write_text(pages["demo.md"])
    (out / "old.md").write_text("x")
    assert mr.detail_problems(pages, out) == ["docs/results/old.md has no benchmarks/results "
                                              "JSON: delete it"]


def test_version_follows_the_changelog():
    import granlab

    top = re.search(r"^## \[(\d+\.\d+\.\d+)\]", (ROOT / "CHANGELOG.md").read_text(), re.M)
    assert top and top.group(1) == granlab.__version__
    toml = (ROOT / "pyproject.toml").read_text()
    assert f'version = "{granlab.__version__}"' in toml


# -- each check fails when its rule is broken ------------------------------------------
def _site(tmp: Path, readme: str, pages: dict[str, str]) -> Path:
    (tmp / "docs").mkdir()
    (tmp / "README.md").write_text(readme)
    for name, text in pages.items():
        (tmp / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp / name).write_text(text)
    return tmp


def test_reachability_check_finds_an_orphan_and_a_deep_page(tmp_path):
    root = _site(tmp_path, "[all](docs/index.md)\n", {
        "docs/index.md": "[a](a.md)\n```\n[hidden](orphan.md)\n```\n",
        "docs/a.md": "[b](stages/b.md) [web](https://x.org/c.md)\n",
        "docs/stages/b.md": "back to [index](../index.md)\n",
        "docs/orphan.md": "nobody links here\n",
        "CHANGELOG.md": "# Changelog\n",
    })
    assert unreachable(root) == ["CHANGELOG.md", "docs/orphan.md", "docs/stages/b.md"]
    assert unreachable(root, depth=3) == ["CHANGELOG.md", "docs/orphan.md"]


def test_link_check_finds_a_broken_link(tmp_path):
    root = _site(tmp_path, "[gone](docs/gone.md) [ok](docs/index.md#top)\n",
                 {"docs/index.md": "# index\n"})
    assert broken_links([root / "README.md"]) == ["README.md: docs/gone.md"]


@pytest.mark.parametrize("line, pattern, hit", [
    ("see " + "DESIGN" + ".md §5 for the physics", BRIEF, True),
    ("a pair appears twice (" + "DESIGN" + " §4)", BRIEF, True),
    ("the blur_rescue design stride", BRIEF, False),
    ("python /work/venv/bin/python x.py", MACHINE_PATH, True),
    ("data in /tmp/fin-demo-data/twin-demo", MACHINE_PATH, True),
    ("the files of ../shared/data/real/", MACHINE_PATH, False),
    ("converged 0.94 (S3-H1)", LABELS, True),
    ("shared by ~8 agents", LABELS, True),
    ("History (the runs before, kept for the record):", LABELS, True),
    ("the H4 defaults", LABELS, True),
    ("v_slip from the three outermost rings", LABELS, False),
])
def test_text_checks_flag_what_they_should(tmp_path, line, pattern, hit):
    f = tmp_path / "page.md"
    f.write_text(f"# page\n\n{line}\n")
    assert bool(matches([f], pattern)) is hit


def test_results_check_finds_a_stale_and_an_oversized_page(tmp_path):
    mr = _load("make_results")
    res = _load("_results")
    folder = tmp_path / "results"
    res.write_result("demo", "Demo", "python benchmarks/bench_demo.py", [
        res.table("t", ["a", "b"], [["x", 1.234567]], "notes")],
        data="twin (granlab-generated)", date="2026-12-20", machine_text="test machine",
        path=folder / "demo.json")
    text = mr.render(folder)
    assert "| x | 1.235 |" in mr.render_details(folder)["demo.md"]
    assert "`python benchmarks/bench_demo.py`" in text
    assert mr.problems(text, text) == []
    assert any("stale" in p for p in mr.problems(text, text.replace("2026-12-20", "2026-1")))
    assert any("stale" in p for p in mr.problems(text, None))
    big = "x" * (mr.MAX_BYTES + 1)
    assert any("over" in p for p in mr.problems(big, big))


def test_results_files_are_validated_with_file_and_key_named(tmp_path):
    mr = _load("make_results")
    folder = tmp_path / "results"
    folder.mkdir()
    good = {"benchmark": "x", "title": "X", "command": "python benchmarks/x.py",
            "date": "2026-12-20", "machine": "m", "data": "d",
            "tables": [{"title": "t", "columns": ["a", "b"], "rows": [[1, 2]]}]}
    for change, message in (({"date": "yesterday"}, "'date'"),
                            ({"tables": [{"title": "t", "columns": ["a"], "rows": [[1, 2]]}]},
                             "rows[0]"),
                            ({"benchmark": "y"}, "file stem"),
                            ({"command": ""}, "'command'")):
        (folder / "x.json").write_text(json.dumps({**good, **change}))
        with pytest.raises(mr.ResultsError, match=re.escape(message)) as err:
            mr.load_results(folder)
        assert "x.json" in str(err.value)
    bad = dict(good)
    del bad["machine"]
    (folder / "x.json").write_text(json.dumps(bad))
    with pytest.raises(mr.ResultsError, match="missing keys.*machine"):
        mr.load_results(folder)


def test_result_commands_carry_no_machine_paths():
    res = _load("_results")
    cmd = res.command_line([str(ROOT / "benchmarks" / "bench_x.py"), "/tmp/a/twin-demo",
                            f"--png={ROOT / 'docs' / 'img' / 'x.png'}", "--n", "3"])
    assert cmd == "python benchmarks/bench_x.py DIR/twin-demo --png=docs/img/x.png --n 3"
