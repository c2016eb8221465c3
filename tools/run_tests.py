"""Run the whole test suite the way CI does (``make test``).

0. ``tools/check.py --no-tests``: ruff (lint, format), mypy, the import contracts;
1. pytest over the ``compute`` tests (``tests/conftest.py``: files that only compute),
   two at a time (pytest-xdist, one file per worker);
2. pytest over the rest but the ``vcan`` tests, one at a time: live processes whose
   rates, losses and stop times are bounded run alone on the machine;
3. ``tools/vcan-test``: the tests that need a real SocketCAN bus, natively where
   vcan0 exists, otherwise in a Linux guest under QEMU (it installs what it needs
   when it can, and fails loudly when it cannot).  That install (``--prepare``: about
   a minute of Debian packages on a fresh machine) runs from the start, beside parts 0
   and 1, whose tests bound no time.

pytest's exit code 5 ("no tests collected") is a failure in every part.  The exit
code is non-zero if any part fails.  ``--no-vcan`` skips part 3 for quick local
runs and says so; CI never passes it.  Extra arguments go to both pytest runs.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    extra = list(sys.argv[1:] if argv is None else argv)
    skip_vcan = "--no-vcan" in extra
    extra = [a for a in extra if a != "--no-vcan"]
    prep_log = tempfile.TemporaryFile(mode="w+")
    prep = (
        None
        if skip_vcan
        else subprocess.Popen([sys.executable, str(REPO / "tools" / "vcan-test"), "--prepare"], cwd=REPO, stdout=prep_log, stderr=subprocess.STDOUT)
    )
    check = [sys.executable, str(REPO / "tools" / "check.py"), "--no-tests"]
    print("+", " ".join(check), flush=True)
    crc = subprocess.call(check, cwd=REPO)
    if crc != 0:
        print(f"error: the static checks failed (exit {crc})", file=sys.stderr)
    rc = 0
    for what, marks, more in (
        ("the compute tests, two at a time", "compute and not vcan", ["-n", "2", "--dist", "loadfile"]),
        ("the live tests, one at a time", "not compute and not vcan", []),
    ):
        if what.startswith("the live") and prep is not None:
            prep.wait()  # the live tests run alone on the machine
        cmd = [sys.executable, "-m", "pytest", "-m", marks, *more, "--durations=20", *extra]  # the slowest, in the CI log
        print(f"+ {what}: {' '.join(cmd)}", flush=True)
        prc = subprocess.call(cmd, cwd=REPO)
        if prc == 5:
            print(f"error: pytest collected no tests (exit 5) for {what}: treating as a failure", file=sys.stderr)
            prc = 1
        rc = rc or prc
    if skip_vcan:
        print("warning: --no-vcan: the SocketCAN tests were NOT run", file=sys.stderr)
        return crc or rc
    assert prep is not None
    prep_log.seek(0)
    sys.stdout.write(prep_log.read())
    if prep.returncode != 0:
        print(f"warning: tools/vcan-test --prepare exited {prep.returncode}; the run below says why", file=sys.stderr)
    vcmd = [sys.executable, str(REPO / "tools" / "vcan-test")]
    print("+", " ".join(vcmd), flush=True)
    vrc = subprocess.call(vcmd, cwd=REPO)
    if vrc != 0:
        print(f"error: the vcan tests failed (exit {vrc})", file=sys.stderr)
    return crc or rc or vrc


if __name__ == "__main__":
    raise SystemExit(main())
