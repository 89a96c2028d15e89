"""The README's demo table, regenerated from a demo run's errors.json.

    .venv/bin/python tools/demo_table.py out/demo/errors.json            # print it
    .venv/bin/python tools/demo_table.py out/demo/errors.json --readme README.md --note "…"

With ``--readme`` the text between ``<!-- demo-table:start -->`` and
``<!-- demo-table:end -->`` is replaced (atomically) by the table and the note.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipeline.core import PipelineError, write_text_atomic
from pipeline.report import markdown_error_table

START, END = "<!-- demo-table:start -->", "<!-- demo-table:end -->"


def replace_table(text: str, table: str, where: str) -> str:
    if text.count(START) != 1 or text.count(END) != 1 or text.index(START) > text.index(END):
        raise PipelineError(f"{where}: needs one {START} … {END} pair")
    head, rest = text.split(START)
    _, tail = rest.split(END)
    return f"{head}{START}\n{table}\n{END}{tail}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("errors", type=Path, help="a demo run's errors.json")
    parser.add_argument("--readme", type=Path, help="Markdown file whose marked table is replaced")
    parser.add_argument("--note", default="", help="a line under the table (version, date, machine)")
    args = parser.parse_args(argv)
    try:
        rows = json.loads(args.errors.read_text(encoding="utf-8"))["rows"]
        table = markdown_error_table(rows) + (f"\n\n{args.note}" if args.note else "")
        if args.readme is None:
            print(table)
            return 0
        write_text_atomic(args.readme, replace_table(args.readme.read_text(encoding="utf-8"), table, args.readme))
    except (OSError, KeyError, json.JSONDecodeError, PipelineError) as exc:
        print(f"error: {args.errors}: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
