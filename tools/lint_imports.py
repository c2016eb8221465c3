"""Check the import contracts of ``pyproject.toml`` ([tool.importlinter]) with import-linter.

import-linter walks the package's files, so it runs on the installed layout
(``tools/staged.py``).  Exit code: lint-imports'.

    python tools/lint_imports.py [lint-imports options, e.g. --verbose]
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tools/ is not a package
import staged  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    lint = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    if lint is None:
        print("error: lint-imports not found: pip install import-linter (make venv installs it)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="proprio-layers-") as tmp:
        links = staged.stage(Path(tmp))
        r = subprocess.run(
            [lint, "--no-cache", str(staged.REPO / "pyproject.toml"), *args], cwd=tmp, env={**os.environ, "PYTHONPATH": tmp}, capture_output=True, text=True
        )
        sys.stdout.write(staged.unstage(r.stdout, Path(tmp), links))
        sys.stderr.write(staged.unstage(r.stderr, Path(tmp), links))
        return r.returncode


if __name__ == "__main__":
    raise SystemExit(main())
