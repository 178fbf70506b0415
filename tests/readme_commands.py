"""The commands in README.md's code blocks, and how the suite shortens them (shared by two tests)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"

# Short values for the flags that set a run's length, so the README's commands run in seconds.
SHORT = {"--duration": "0.2", "--samples": "20", "--steps": "20", "--random": "2"}


def code_blocks(lang: str) -> list[str]:
    """The bodies of README code blocks of one language (``sh``, ``python``)."""
    return re.findall(rf"^```{lang}\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def sh_commands() -> list[list[str]]:
    """Every command line of the README's ``sh`` blocks, split as the shell would, comments dropped."""
    out = []
    for block in code_blocks("sh"):
        for line in block.splitlines():
            args = shlex.split(line, comments=True)
            if args:
                out.append(args)
    return out


def shorten(args: list[str], out_dir: Path | None = None) -> list[str]:
    """``args`` with the run-length flags set to SHORT and ``--out`` moved under ``out_dir``."""
    args = list(args)
    for i, a in enumerate(args[:-1]):
        if a in SHORT:
            args[i + 1] = SHORT[a]
        if a == "--out" and out_dir is not None:
            args[i + 1] = str(out_dir / args[i + 1])
    return args
