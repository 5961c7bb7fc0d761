"""The CLI registry is lazy (no command pays for another's imports) and its help reads right."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

from test_web import make_motion

from tests.conftest import REPO
from vaic import cli

HEAVY = ("torch", "scipy.signal", "mujoco", "numba", "viser", "onnxruntime")


def _imported_after(args: list[str]) -> tuple[int, list[str], str]:
    code = (
        "import sys, json\n"
        "from vaic.cli import main\n"
        f"rc = main({args!r})\n"
        f"print(json.dumps([rc, sorted(m for m in sys.modules if m in {HEAVY!r})]))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300
    )
    rc, heavy = json.loads(proc.stdout.strip().splitlines()[-1])
    return rc, heavy, proc.stdout


def test_help_and_info_import_no_heavy_module(tmp_path):
    rc, heavy, out = _imported_after(["--help"])
    assert rc == 0 and heavy == [] and "retarget" in out and "info" in out
    motion = make_motion(frames=4).save(tmp_path / "m.npz")
    rc, heavy, out = _imported_after(["info", str(motion), "--json"])
    assert rc == 0 and heavy == [], heavy
    assert '"frames": 4' in out


def test_subcommand_help_has_no_broken_looking_text():
    texts = {}
    for name in ("retarget", "export", "commands", "info", "objects", "view"):
        proc = subprocess.run(
            [sys.executable, "-m", "vaic", name, "--help"],
            capture_output=True,
            text=True,
            cwd=REPO,
            timeout=300,
            env={**os.environ, "COLUMNS": "120"},
        )
        assert proc.returncode == 0, proc.stderr
        texts[name] = text = proc.stdout
        assert "--no-no-" not in text and "(default: )" not in text, name
        # positionals say whether they are needed (`vaic view` takes none with --db)
        assert ("(optional with --db)" if name == "view" else "(required)") in text, name
    assert "--no-progress" in texts["retarget"] and "--skip-existing" in texts["retarget"]


def test_unknown_command_and_no_command(capsys):
    assert cli.main(["dance"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'dance'" in err and "retarget" in err
    assert cli.main([]) == 2


def test_an_eager_entry_still_works(monkeypatch, capsys):
    @dataclasses.dataclass(frozen=True)
    class Echo:
        """Echo a word."""

        word: str = "hi"

    monkeypatch.setitem(cli.COMMANDS, "echo", (Echo, lambda c: print(c.word) or 0))
    assert cli.main(["echo", "--word", "yo"]) == 0
    assert capsys.readouterr().out.strip() == "yo"
    cli._print_help()
    assert "echo      Echo a word" in capsys.readouterr().out
