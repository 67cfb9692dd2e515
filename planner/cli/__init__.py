"""The ``uavplan`` command: run, compare, montecarlo, export, demo, validate.

Installed as the console script ``uavplan`` and runnable as ``python -m planner``. Every
subcommand has ``--help`` with examples. Exit codes: 0 success; 2 bad usage or a bad
scenario file (one line on stderr naming the file, the key, what is expected and what was
given; no traceback); 1 anything else (the error is logged; the traceback only with
``--debug`` or ``--verbose``). Every file is written atomically.
"""

from __future__ import annotations

import logging
import sys
import traceback
from typing import Sequence

from ..studies.montecarlo import CampaignMismatchError
from .common import DEMO_STEPS, PROG, UsageError, _one_line, demo_scenario_path, log
from .parser import build_parser

__all__ = ["main", "build_parser", "demo_scenario_path", "DEMO_STEPS", "UsageError"]


def _configure_logging(verbose: bool, debug: bool) -> None:
    level = logging.DEBUG if debug else logging.INFO if verbose else logging.WARNING
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{PROG}: %(levelname)s: %(message)s"))
    root = logging.getLogger()
    for old in [h for h in root.handlers if getattr(h, "_uavplan", False)]:
        root.removeHandler(old)
    handler._uavplan = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(level)
    if not debug:
        # Library chatter (IPOPT fallbacks are counted in the report) stays below warnings.
        for name in ("distributed", "matplotlib", "PIL"):
            logging.getLogger(name).setLevel(logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``uavplan`` command; returns the exit code."""
    if "matplotlib.pyplot" not in sys.modules:
        import matplotlib

        matplotlib.use("Agg")  # the command only writes files
    parser = build_parser()
    args = parser.parse_args(argv)  # exits 2 on bad usage
    verbose, debug = getattr(args, "verbose", False), getattr(args, "debug", False)
    _configure_logging(verbose, debug)
    try:
        return int(args.handler(args) or 0)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the command's last line of defence
        if isinstance(exc, CampaignMismatchError):
            print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
            return 2
        if verbose or debug:
            traceback.print_exc(file=sys.stderr)
        log.error("%s: %s%s", type(exc).__name__, _one_line(exc), "" if (verbose or debug) else " (--debug shows the traceback)")
        return 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
