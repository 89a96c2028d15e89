"""Fails when a tracked file speaks of development history instead of versions and dates.

The product (code, tests, docs, README) describes what it is; how it got there lives in
commit messages and CHANGELOG.md by version and date. Flagged: development sessions or
rounds by number or ordinal, issue numbers, and commit hashes. Data files under assets/
are left alone (they carry their sources' own headers).

    python tools/check_wording.py [PATH ...]     # default: every file git tracks or would add
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ORDINALS = (
    "first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|eleventh|twelfth|"
    "thirteenth|previous|earlier|later|last|next|this|that|one"
)
PATTERNS = [
    (re.compile(rf"\bsessions?\s+\d+|\b(?:{ORDINALS})\s+sessions?\b(?:'s)?", re.I), "a development session"),
    (re.compile(r"\brounds?\s+\d+\b", re.I), "a development round"),
    (re.compile(r"\bissues?\s*#?\d+|\bPR\s*#\d+", re.I), "an issue number"),
    (re.compile(r"\bcommits?\s+`?[0-9a-f]{7,40}\b", re.I), "a commit hash"),
    (re.compile(r"`(?=[0-9a-f]*\d)(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}`"), "a commit hash"),
    (
        re.compile(r"\b(?:at|from|since|before|after|of)\s+(?=[0-9a-f]*\d)(?=[0-9a-f]*[a-f])[0-9a-f]{7,12}\b"),
        "a commit hash",
    ),
]
SKIP_PARTS = {"assets", ".git", ".venv", "out", "dist", "build"}
SELF = Path(__file__).resolve()


def candidate_files(root: Path) -> list[Path]:
    listing = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=root,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.splitlines()
    return [root / name for name in listing]


def findings(path: Path):
    try:
        text = path.read_text(encoding="utf-8")
    except (UnicodeDecodeError, OSError):
        return
    for number, line in enumerate(text.splitlines(), start=1):
        for pattern, what in PATTERNS:
            match = pattern.search(line)
            if match:
                yield number, what, match.group(0)


def main(argv: list[str]) -> int:
    root = Path(__file__).resolve().parents[1]
    paths = [Path(a) for a in argv] or candidate_files(root)
    bad = 0
    for path in paths:
        if path.resolve() == SELF or SKIP_PARTS & set(path.resolve().relative_to(root).parts[:1]):
            continue
        if not path.is_file():
            continue
        for number, what, text in findings(path):
            print(f"{path.relative_to(root)}:{number}: {what}: {text!r}")
            bad += 1
    if bad:
        print(f"{bad} mention(s) of development history: say versions and dates instead", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
