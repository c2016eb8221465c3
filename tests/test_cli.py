"""The command line's options: every default shown in ``--help`` (timeouts especially), and
``watch --rate-hz`` checked like ``foxglove --rate-hz`` (exit 2, one line naming it)."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys

import pytest

from conftest import REPO
from proprio import cli


def _help(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    with pytest.raises(SystemExit) as e:
        cli.main([*argv, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def _subcommands() -> list[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """(argv prefix, parser) of every subcommand, ``bench accuracy`` and ``bench perf`` included."""
    out: list[tuple[tuple[str, ...], argparse.ArgumentParser]] = []

    def walk(prefix: tuple[str, ...], p: argparse.ArgumentParser) -> None:
        subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        if prefix:
            out.append((prefix, p))
        for a in subs:
            for name, sp in a.choices.items():
                walk((*prefix, name), sp)

    walk((), cli.parser())
    return out


def _option_help(text: str, option: str) -> str:
    """The help of one option in ``--help`` output (its lines joined, whitespace collapsed)."""
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if re.match(rf"\s+(-\S+ \S+, )?{re.escape(option)}\b", ln))
    chunk = [lines[start]]
    for ln in lines[start + 1 :]:
        if re.match(r"\s{2}-", ln) or not ln.startswith("  "):
            break
        chunk.append(ln)
    return " ".join(" ".join(chunk).split())


TIMEOUTS = {"watch": 5.0, "tare": 10.0, "foxglove": 10.0, "record": 10.0}


@pytest.mark.parametrize("command", sorted(TIMEOUTS))
def test_timeout_defaults_are_in_help(command: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "120")
    h = _option_help(_help(capsys, command), "--timeout")
    assert f"(default: {TIMEOUTS[command]:g} s)" in h, h


def test_every_command_with_a_timeout_is_checked() -> None:
    have = {" ".join(prefix) for prefix, p in _subcommands() if any("--timeout" in a.option_strings for a in p._actions)}
    assert have == set(TIMEOUTS)


def test_every_default_is_shown_in_help(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Every option with a meaningful default (not None, a flag's False, a repeatable option's
    []) names it in its help, in the words of the help or as "(default: X)"."""
    monkeypatch.setenv("COLUMNS", "120")
    missing = []
    for prefix, p in _subcommands():
        text = _help(capsys, *prefix)
        for a in p._actions:
            d = a.default
            if not a.option_strings or a.help == argparse.SUPPRESS or d is None or isinstance(d, bool) or d == [] or d is argparse.SUPPRESS:
                continue
            h = _option_help(text, a.option_strings[0])
            shown = f"{d:g}" if isinstance(d, float) else str(d)
            if "default" not in h or shown.strip("./") not in h:
                missing.append(f"{' '.join(prefix)} {a.option_strings[0]} (default {d!r}): {h}")
    assert not missing, "\n".join(missing)


def test_watch_rate_hz_default_and_help(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    from proprio.core.client import DASHBOARD_RATE_HZ
    from proprio.gateway.foxglove_bridge import DASHBOARD_RATE_HZ as BRIDGE_RATE_HZ

    monkeypatch.setenv("COLUMNS", "120")
    assert BRIDGE_RATE_HZ == DASHBOARD_RATE_HZ  # one dashboard rate for both
    for command in ("watch", "foxglove"):
        assert cli.parser().parse_args([command]).rate_hz == DASHBOARD_RATE_HZ
        h = _option_help(_help(capsys, command), "--rate-hz")
        assert f"(default: {DASHBOARD_RATE_HZ:g} Hz" in h and "0 = every sample" in h, h
    assert cli.parser().parse_args(["watch", "--rate-hz", "0"]).rate_hz == 0.0


@pytest.mark.parametrize("value", ["-1", "nan"])
def test_watch_rejects_a_bad_rate_naming_the_option(value: str) -> None:
    r = subprocess.run([sys.executable, "-m", "proprio.cli", "watch", "--rate-hz", value], cwd=REPO, capture_output=True, text=True, timeout=120)
    err = r.stderr.strip()
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert err.startswith("proprio: ") and len(err.splitlines()) == 1 and "--rate-hz" in err, r.stderr
