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


PROMISES = ("completes", "falls", "stands")  # the outcomes a README comment can promise for a `run`


def sh_lines() -> list[tuple[list[str], str]]:
    """Every command line of the README's ``sh`` blocks with its comment (``""`` without one)."""
    out = []
    for block in code_blocks("sh"):
        for line in block.splitlines():
            args = shlex.split(line, comments=True)
            if args:
                parts = re.split(r"\s#\s*", line, maxsplit=1)  # no command here quotes a " # "
                out.append((args, parts[1].strip() if len(parts) > 1 else ""))
    return out


def promise(comment: str) -> tuple[str | None, float | None]:
    """The outcome a command's comment promises: the first of PROMISES it names (``completes``,
    ``falls``, ``stands``; None: it promises only its output files), and the time given right after
    it (``falls at 3.17 s``, ``stands 10 s``), if any."""
    found = [(m.start(), m) for w in PROMISES for m in re.finditer(rf"\b{w}\b(?: at)? ?([0-9.]+ s\b)?", comment)]
    if not found:
        return None, None
    _, m = min(found, key=lambda f: f[0])
    word = m.group(0).split()[0]
    return word, float(m.group(1)[:-2]) if m.group(1) else None


def shorten(args: list[str], out_dir: Path | None = None) -> list[str]:
    """``args`` with the run-length flags set to SHORT and ``--out`` moved under ``out_dir``."""
    args = list(args)
    for i, a in enumerate(args[:-1]):
        if a in SHORT:
            args[i + 1] = SHORT[a]
        if a == "--out" and out_dir is not None:
            args[i + 1] = str(out_dir / args[i + 1])
    return args
