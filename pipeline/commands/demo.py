"""``demo``: the whole capture story on the bundled assets (what ``make demo`` runs)."""


def register(subparsers):
    p = subparsers.add_parser(
        "demo",
        help="run the demo on the bundled assets",
        description="Run every step of the demo on the bundled assets, writing into --out. "
        "Finished steps are reused when the command is run again.",
    )
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.set_defaults(func=_demo)


def _demo(args) -> int:
    # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
    from ..demo import run_demo

    return run_demo(args.out)
