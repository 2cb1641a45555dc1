"""How long udit takes to answer before it does any work: ``udit --help``, each tool's ``--help``, and
``udit fit --help`` (udit's own, read from the source; ``fit --help_full`` is LightningCLI's, which
imports Lightning), against ``python -c pass`` in the same run. Median of ``--repeats`` fresh
processes each.

    python benchmarks/startup.py
    python benchmarks/startup.py --repeats 9 --command="--help" --command="eval --help"
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import time

COMMANDS = ["--help", "--version", "eval --help", "serve --help", "grid --help", "collect --help", "fit --help"]


def seconds(argv: list[str], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--command", action="append", dest="commands",
                   help=f"udit's arguments as one string (repeat; --command='--help'); default: {COMMANDS}")
    a = p.parse_args()
    udit = shutil.which("udit") or sys.exit("udit is not on PATH: install it first (pip install -e .)")
    base = seconds([sys.executable, "-c", "pass"], a.repeats)
    print(f"{'command':<24} {'median s':>9} {'x python -c pass':>17}")
    print(f"{'python -c pass':<24} {base:>9.3f} {1.0:>17.1f}")
    for command in a.commands or COMMANDS:
        t = seconds([udit, *command.split()], a.repeats)
        print(f"{'udit ' + command:<24} {t:>9.3f} {t / base:>17.1f}")


if __name__ == "__main__":
    main()
