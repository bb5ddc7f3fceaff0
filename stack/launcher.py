"""Child processes of the stack: how to start ``blimp`` subcommands from this environment."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path


def blimp_argv() -> list[str]:
    """How to start ``blimp`` as a subprocess of this environment: its console script beside the running
    interpreter, else the one on PATH, else ``python -m commands``."""
    exe = Path(sys.executable).with_name("blimp")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("blimp")
    return [found] if found else [sys.executable, "-m", "commands"]
