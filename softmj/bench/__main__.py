"""Benchmarks: `python -m softmj.bench
core|effects|cosim|contact|energy|study|volumetric|conserving [--quick] [--json]`.

core      step cost, MuJoCo flex beside it, what accuracy costs (softmj.bench.core)
effects   per-step cost of each scene effect; switched-off effects cost nothing
          (softmj.bench.effects)
cosim     coupling step split and cost over the bare soft step, grasp-lift real-time factor,
          MuJoCo flex pushed by the same finger, the BADQACC case (softmj.bench.cosim)
contact   the soft step with its contact solve (FE core only) against the bare step, by
          cube size: held, changing and first contact sets, a grip constraint starting and
          ending, growth in the contact count (softmj.bench.contact)
energy    the always-on energy check's cost per step against the step and against the
          energy account (softmj.bench.energy)
study     a 16-variant study on local Ray against the same variants one by one in this
          process: parallel efficiency, per-task overhead (softmj.bench.study)
volumetric  nnz, factor, solve and step time of each `volumetric` option against the
          standard element, and the corotational step with "averaged" against the standard
          corotational one (softmj.bench.volumetric)
conserving  the energy-momentum step against the midpoint rule's Newton step of a spinning
          corotational box: cost, iterations, energy kept (softmj.bench.conserving)
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

SUITES = ("core", "effects", "cosim", "contact", "energy", "study", "volumetric", "conserving")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="softmj bench", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("suite", choices=SUITES, help="which benchmark to run")
    parser.add_argument("--quick", action="store_true", help="smaller cases, fewer rounds")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args(argv)
    suite = importlib.import_module(f"softmj.bench.{args.suite}")
    result = suite.run(quick=args.quick)
    print(suite.report(result))
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
