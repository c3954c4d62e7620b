"""``ssins report RUN_OR_STUDY``: one self-contained HTML page (tables, embedded PNGs; nothing fetched)."""

import argparse

from .. import checks
from ..cli import CommandError
from . import Subparsers

#: a study JSON of a long run at a fine output interval is tens of MB
MAX_STUDY_BYTES = 256 << 20


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("report", help="self-contained HTML report of a run, a comparison or a study",
                       description="RUN_OR_STUDY: a study JSON (ssins budget / montecarlo / covariance / attribute / "
                                   "study bandwidth --json, ssins compare --json: any JSON with 'kind', 'rows', "
                                   "'plots') or the output directory of ssins run.")
    p.add_argument("source", metavar="RUN_OR_STUDY")
    p.add_argument("--out", help="HTML file (default: next to the input, .html / report.html)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> None:
    from ..report.html import ReportError, write_report
    if checks.input_path(args.source, "RUN_OR_STUDY").is_file():
        checks.input_file(args.source, "RUN_OR_STUDY", MAX_STUDY_BYTES)
    if args.out is not None:
        checks.output_file(args.out, "--out")
    try:
        out, page = write_report(args.source, args.out)
    except ReportError as exc:
        raise CommandError(str(exc)) from None
    print(f"wrote {out} ({len(page.tables)} tables, {len(page.images)} images, self-contained)")
