"""Bag -> results time of ``rcrid analyze`` for 1, 2 and 3 axes (issue 11).

Each stage's plan runs offline in closed loop with its Cexp (``sim_plant``), the record is
written as a bag by rcrid's writer, and ``rcrid analyze BAG --config CFG --no-plots`` is
timed as a whole process (import, read, identify, write), best of two runs:

- 1x1: ``examples/plants/siso_1khz.yaml`` with ``examples/plans/siso_1khz_plan.yaml``;
- 2x2: the built-in wafer stage with the default plan (what ``make demo`` analyses);
- 3x3: ``examples/plants/three_axis_10khz.yaml`` with its plan at 10 kHz.

The fit and bound settings of the 1x1 and 3x3 rows are those of
``tests/test_any_stage_chain.py``; the 2x2 row uses the packaged pipeline configuration.
The ratio column is each row's time over the 2x2 row's, measured in the same run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def _record(stage, plan, C, seed: int = 3):
    from sim_plant.model import NoiseConfig, simulated_record

    noise = stage.noise if getattr(stage, "noise", None) is not None else None
    cfg = (NoiseConfig(noise.measurement_std, noise.disturbance_std, seed) if noise
           else NoiseConfig(seed=seed))
    return simulated_record(plan, cfg, C, source=plan.name, stage=stage)


def _cases(tmp: Path) -> list[tuple[str, Path, Path, int]]:
    sys.path.insert(0, str(ROOT / "tests"))
    from test_any_stage_chain import CASES

    from rcrid_nodes.bag import write_record
    from rcrid_nodes.controller import cexp
    from rcrid_nodes.experiment import config_path
    from rcrid_nodes.plan import load_plan
    from sim_plant.model import WAFER_STAGE
    from sim_plant.plant_file import load_plant_file

    out = []
    for label, name in (("1x1 at 1 kHz", "siso_1khz"), ("2x2 at 2.5 kHz", None),
                        ("3x3 at 10 kHz", "three_axis_10khz")):
        if name is None:
            stage, plan, C = WAFER_STAGE, load_plan(config_path("default_plan.yaml")), cexp()
            cfg_path = Path(config_path("pipeline.yaml"))
        else:
            case = CASES[name]
            stage = load_plant_file(ROOT / "examples" / "plants" / case["plant"])
            plan = load_plan(ROOT / "examples" / "plans" / case["plan"])
            C = cexp(case["mass"], case["bandwidth"], n_axes=plan.n_axes,
                     sample_time=plan.sample_time)
            weights = tmp / f"{name}_weights.yaml"
            weights.write_text(yaml.safe_dump(case["weights"]))
            cfg_path = tmp / f"{name}_pipeline.yaml"
            cfg_path.write_text(yaml.safe_dump({
                "order": case["order"], "weights_file": str(weights),
                "n_bound_frequencies": 300, "bounds_max_points": 2000, "n_starts": 1,
                "lawson_iterations": 4}))
        bag = tmp / f"bag_{plan.n_axes}"
        write_record(bag, _record(stage, plan, C))
        out.append((label, bag, cfg_path, plan.total_samples))
    return out


def _time(bag: Path, cfg: Path, out: Path) -> float:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT / "rcrid_nodes"), str(ROOT / "sim_plant"), os.environ.get("PYTHONPATH", "")]))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "rcrid_nodes.cli.main", "analyze", str(bag), "-o",
                    str(out), "--config", str(cfg), "--no-plots", "--quiet"], check=True,
                   env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        rows = []
        for label, bag, cfg, n in _cases(tmp):
            best = min(_time(bag, cfg, tmp / f"out_{i}") for i in range(2))
            rows.append((label, n, best))
    ref = next(t for label, _, t in rows if label.startswith("2x2"))
    print("| system | samples | bag -> results [s] | / 2x2 |")
    print("|---|---|---|---|")
    for label, n, t in rows:
        print(f"| {label} | {n} | {t:.2f} | {t / ref:.2f} |")


if __name__ == "__main__":
    main()
