"""``report``: the report of a recorded experiment run, from its bags alone.

``report RUN_DIR|BAG [--out DIR] [--json]``
    Reads every bag of a run directory that ``experiment run SCENARIO.yaml --record DIR`` wrote (or
    one bag), computes each run's metrics as the live runner did, and writes ``report.md`` and
    ``figures/*.png`` into ``--out`` (default: the run directory, or the bag's parent). Prints the
    runs and their RMS error table; bags that were not finalized or lack topics are reported with
    what is missing. With ``--json`` the last line on stdout is one JSON object: ``scenario``,
    ``runs`` ({run: metrics}) and every metric nested by the run's path (``rms_um`` ->
    ``{"lqgi": {"levitate": {...}}}``).

Exit codes: 0 done, 1 the path is missing or unreadable (the message names it and why), 2 bad
arguments.
"""

from __future__ import annotations

import json
import sys

from amb_driver.framework.arguments import CliParser, run_command
from amb_driver.errors import BagError
from amb_ident.errors import RunReportError
from amb_bringup.run_report import metrics_json, report_run, summary_text


def build_parser() -> CliParser:
    parser = CliParser(prog="report", description=__doc__.split("\n\n")[0])
    parser.add_argument("path", metavar="RUN_DIR|BAG",
                        help="a run directory (one bag per run) or a single bag directory")
    parser.add_argument("--out", metavar="DIR", help="where report.md and figures/ go "
                        "(default: the run directory, or the bag's parent)")
    parser.add_argument("--json", action="store_true",
                        help="print the metrics as one JSON object on the last line")
    return parser


def run_command_line(argv: list[str] | None) -> int:
    """The report ``argv`` asks for, its arguments checked first (UsageError)."""
    args = build_parser().parse_args(argv)
    report = report_run(args.path, args.out)
    print(summary_text(report))
    if args.json:
        print(json.dumps(metrics_json(report)))
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_command("report", lambda: run_command_line(argv), failures=(RunReportError, BagError, OSError))


if __name__ == "__main__":
    sys.exit(main())
