"""Benchmarks: `python -m softmj.bench core [--quick] [--json]` (figures, not tests)."""

from __future__ import annotations

import argparse
import json
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="softmj bench", description=__doc__)
    parser.add_argument("suite", choices=("core",), help="which benchmark to run")
    parser.add_argument("--quick", action="store_true", help="smaller cases, looser reference")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args(argv)
    from softmj.bench import core

    result = core.run(quick=args.quick)
    print(core.report(result))
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
