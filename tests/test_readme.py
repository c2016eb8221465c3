"""The documentation stays true: the config reference is the schema's, every command is
documented and exists, every relative link resolves, and the README stays short."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

from conftest import REPO

README_MAX_LINES = 250
# a Markdown link or image target: ](target) or ](target "title")
LINK = re.compile(r"\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.MULTILINE | re.DOTALL)


def _tool(name: str) -> ModuleType:
    """Import ``tools/<name>.py`` by its path (tools/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"_tool_{name}", REPO / "tools" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _pages() -> list[Path]:
    return [REPO / "README.md", REPO / "CHANGELOG.md", *sorted((REPO / "docs").glob("*.md"))]


def relative_links(text: str) -> list[str]:
    """The relative link targets of a Markdown text (outside fenced code), fragments cut off."""
    out = []
    for target in LINK.findall(FENCE.sub("", text)):
        if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) or target.startswith("#"):
            continue  # http(s)://, mailto:, ... or an anchor in the same page
        out.append(target.split("#", 1)[0])
    return out


def test_config_reference_matches_the_schema() -> None:
    config_reference = _tool("config_reference")
    assert config_reference.PAGE == REPO / "docs" / "config.md"
    assert config_reference.section() == config_reference.reference(), "run: python tools/config_reference.py --update"


@pytest.mark.slow
def test_every_command_is_documented_and_has_help() -> None:
    from proprio.cli import COMMANDS

    text = (REPO / "README.md").read_text()
    for cmd in COMMANDS:
        assert f"`proprio {cmd}" in text
        r = subprocess.run([sys.executable, "-m", "proprio.cli", cmd, "--help"], cwd=REPO, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and "usage" in r.stdout


def test_ci_runs_exactly_the_readme_test_command() -> None:
    assert "make test" in (REPO / "README.md").read_text()
    ci = [ln for ln in (REPO / ".ci" / "run").read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    assert ci[-1].strip() == "make test"


def test_the_link_finder_sees_what_it_must() -> None:
    text = 'a [x](docs/a.md) b ![p](img.png "t") [y](https://e.org/z) [z](#here) [w](b.md#sec)\n```\n[c](code.md)\n```\n'
    assert relative_links(text) == ["docs/a.md", "img.png", "b.md"]


def test_every_relative_link_resolves() -> None:
    broken = []
    for page in _pages():
        for target in relative_links(page.read_text()):
            if not (page.parent / target).exists():
                broken.append(f"{page.relative_to(REPO)}: {target}")
    assert not broken, "links to nothing:\n" + "\n".join(broken)


def test_readme_is_short() -> None:
    n = len((REPO / "README.md").read_text().splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines; topic pages belong in docs/"
