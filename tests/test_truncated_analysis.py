"""A bag cut by a crash is not lost: ``rcrid analyze --allow-truncated`` uses its complete part.

The reference bag of a plan with three validation conditions is cut inside the last
experiment and its metadata.yaml removed (what a SIGKILLed recorder leaves). Without the
flag the command refuses with a named error; with it, the pipeline uses the experiments
the complete chunks cover and leaves out the cut one, and says so in the summary.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import yaml
from test_identification_node import MINI_PLAN, write_reference_bag

RCRID = str(Path(sys.executable).parent / "rcrid")


def test_truncated_bag_analyzed_with_flag(tmp_path: Path) -> None:
    plan = copy.deepcopy(MINI_PLAN)
    extra = copy.deepcopy(plan["experiments"][-1])
    extra.update(name="val_corner_r1x", condition="corner", excite=["r1_x"], seed=5)
    plan["experiments"].append(extra)
    (tmp_path / "plan.yaml").write_text(yaml.safe_dump(plan))
    bag = tmp_path / "cut"
    write_reference_bag(bag, tmp_path / "plan.yaml")
    mcap = bag / "cut_0.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(0.88 * len(data))])  # inside the last experiment
    (bag / "metadata.yaml").unlink()
    before = mcap.read_bytes()

    refused = subprocess.run([RCRID, "analyze", str(bag), "-o", str(tmp_path / "r0"), "--no-plots"],
                             capture_output=True, text=True, timeout=600)
    assert refused.returncode == 1
    assert "TruncatedBagError" in refused.stderr and "allow_truncated" in refused.stderr
    assert not (tmp_path / "r0" / "results.json").exists()

    out = tmp_path / "r1"
    ok = subprocess.run([RCRID, "analyze", str(bag), "-o", str(out), "--no-plots", "--allow-truncated"],
                        capture_output=True, text=True, timeout=600)
    assert ok.returncode == 0, ok.stderr[-3000:]
    summary = json.loads((out / "results.json").read_text())["summary"]
    groups = summary["validation_groups"]
    assert any(g.endswith(":x_far") for g in groups)
    assert not any(g.endswith(":corner") for g in groups), groups  # the cut experiment
    assert summary["experiments_left_out"] == ["val_corner_r1x"]
    assert mcap.read_bytes() == before  # the input bag is untouched
