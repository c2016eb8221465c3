"""Run the whole test suite the way CI does (``make test``).

pytest's exit code 5 ("no tests collected") is turned into a failure so that a
broken collection can never pass as green.  Tests marked ``vcan`` need a real
SocketCAN interface; they are deselected here and run by ``tools/vcan-test``
when that harness exists.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    extra = list(sys.argv[1:] if argv is None else argv)
    cmd = [sys.executable, "-m", "pytest", "-m", "not vcan", *extra]
    print("+", " ".join(cmd), flush=True)
    rc = subprocess.call(cmd, cwd=REPO)
    if rc == 5:
        print("error: pytest collected no tests (exit 5): treating as a failure", file=sys.stderr)
        return 1
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
