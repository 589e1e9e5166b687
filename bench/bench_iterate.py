"""The identify/design loop on the rig: ``rcrid iterate --rounds 3`` on the default plan.

Each round runs the default plan (identification and validation on three operating
conditions) on the rig with the round's experimental controller (Cexp, then C_1, C_2),
identifies the set, synthesizes the next controller and measures the achieved J(Po, C) of
the controller it ran. Prints the iteration table (``iterate.txt``), whether the certified
J_WC per round is non-increasing (or which round rose and why), and the wall time.

Usage: ``python -m bench iterate`` (or ``python -m bench.bench_iterate [ROUNDS]``); minutes:
132 s of experiment per round at the rig's real-time factor, plus identification and
synthesis.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main(rounds: int = 3) -> None:
    with tempfile.TemporaryDirectory(prefix="rcrid-bench-iterate-") as tmp:
        out = Path(tmp) / "iterate"
        t0 = time.perf_counter()
        proc = subprocess.run(
            [str(Path(sys.executable).with_name("rcrid")), "iterate", "--rounds", str(rounds),
             "-o", str(out), "--no-plots",
             "--domain-id", str(90 + os.getpid() % 10)],
            capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"rcrid iterate exited {proc.returncode}: {proc.stderr[-2000:]}")
        print((out / "iterate.txt").read_text(), end="")
        doc = json.loads((out / "iterate.json").read_text())
        print(f"J_WC non-increasing: {doc['j_wc_non_increasing']}; rounds {rounds}; "
              f"wall time {wall:.0f} s")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
