"""``make check``: the fast tier a developer runs before every commit.

1. ruff: lint, and the format check (``ruff format`` fixes it);
2. mypy over the installed package (on the wheel's layout, ``tools/staged.py``);
3. the import contracts (``tools/lint_imports.py``);
4. the fast tests: pytest without the ``slow`` and ``vcan`` markers.

Every step runs, whatever the one before did; the exit code is non-zero if any
failed, and pytest's exit code 5 (no test collected) counts as a failure.

    python tools/check.py [--no-tests]
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tools/ is not a package
import staged  # noqa: E402

REPO = staged.REPO
BIN = Path(sys.executable).parent
# what ruff looks at: the packages, tests, tools and examples (scripts without a .py suffix too)
LINTED = [
    *sorted({str(p.relative_to(REPO)) for p in staged.package_dirs().values() if p.parent == REPO}),
    "tests",
    "tools",
    "examples",
    "tools/soak",
    "tools/vcan-test",
]


def _run(name: str, cmd: list[str], **kw: object) -> tuple[str, int, float]:
    print(f"+ {' '.join(cmd)}", flush=True)
    t0 = time.monotonic()
    rc = subprocess.call(cmd, cwd=kw.pop("cwd", REPO), **kw)  # type: ignore[call-overload]
    return name, rc, time.monotonic() - t0


def mypy() -> tuple[str, int, float]:
    """mypy -p proprio on the staged tree, its paths mapped back to the repository's."""
    with tempfile.TemporaryDirectory(prefix="proprio-mypy-") as tmp:
        links = staged.stage(Path(tmp))
        print("+ mypy -p proprio (on the installed layout)", flush=True)
        t0 = time.monotonic()
        r = subprocess.run(
            [str(BIN / "mypy"), "--config-file", str(REPO / "pyproject.toml"), "--cache-dir", str(REPO / ".mypy_cache"), "-p", "proprio"],
            cwd=tmp,
            env={**os.environ, "MYPYPATH": tmp},
            capture_output=True,
            text=True,
        )
        sys.stdout.write(staged.unstage(r.stdout, Path(tmp), links))
        sys.stderr.write(r.stderr)
        return "mypy", r.returncode, time.monotonic() - t0


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    results = [
        _run("ruff check", [str(BIN / "ruff"), "check", *LINTED]),
        _run("ruff format", [str(BIN / "ruff"), "format", "--check", *LINTED]),
        mypy(),
        _run("import contracts", [sys.executable, str(REPO / "tools" / "lint_imports.py")]),
    ]
    if "--no-tests" not in args:
        name, rc, s = _run("fast tests", [sys.executable, "-m", "pytest", "-q", "-m", "not slow and not vcan", "-p", "no:cacheprovider"])
        if rc == 5:
            print("error: pytest collected no tests (exit 5): treating as a failure", file=sys.stderr)
        results.append((name, rc, s))
    print()
    for name, rc, s in results:
        print(f"{'ok  ' if rc == 0 else 'FAIL'} {name} ({s:.0f} s)")
    return 0 if all(rc == 0 for _, rc, _ in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
