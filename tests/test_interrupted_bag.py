"""An interrupted run is analysable: topics cut to their common complete range (issue 10, item 4).

After Ctrl-C, SIGTERM, SIGKILL or a node fault the recorder finalises its bag, but r1 / r2
(published ahead by the excitation node) run ahead of y / u: up to ~100 samples in the
per-sample bags of earlier versions, ``lead_blocks`` blocks (1000 samples) in the rig's block
bags (``test_block_bag_of_an_interrupted_run``). Without
``allow_truncated`` that stays a named ``IndexRangeMismatchError``; with it every sample
topic is cut to the samples present on all of them (from index 0, no gap), with a warning
saying what was cut, and ``rcrid analyze --allow-truncated`` uses every complete experiment.
The rig side (each node killed or stopped mid-run) is ``test_rig.test_runner_names_faulty_node``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import simulated_record
from test_identification_node import MINI_PLAN

from rcrid_nodes.bag import read_bag, write_record
from rcrid_nodes.errors import IndexRangeMismatchError, TruncatedBagWarning
from rcrid_nodes.plan import plan_from_dict

RCRID = str(Path(sys.executable).parent / "rcrid")
AHEAD = 100  # r1 / r2 samples published beyond the last y / u
STOP = 10_500  # the run stopped here: inside the third validation experiment (9000..11999)


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """A finalised bag of a run stopped at sample ``STOP``, y / u ``AHEAD`` samples behind."""
    d = copy.deepcopy(MINI_PLAN)
    extra = copy.deepcopy(d["experiments"][-1])
    extra.update(name="val_corner_r1x", condition="corner", excite=["r1_x"], seed=5)
    d["experiments"].append(extra)
    full = simulated_record(plan_from_dict(d))
    record = dataclasses.replace(
        full, k=full.k[:STOP], y=full.y[:STOP], u=full.u[:STOP], r1=full.r1[:STOP], r2=full.r2[:STOP])
    skip = {(t, k) for t in ("/stage/y", "/stage/u") for k in range(STOP - AHEAD, STOP)}
    bag = write_record(tmp_path_factory.mktemp("interrupted") / "stopped", record, skip=skip)
    return bag, record


def test_without_flag_the_range_error_stays(interrupted) -> None:
    bag, _ = interrupted
    with pytest.raises(IndexRangeMismatchError,
                       match=r"different index ranges: /stage/y 0\.\.10399, /stage/u 0\.\.10399, "
                             r"/excitation/r1 0\.\.10499.*allow_truncated=True"):
        read_bag(bag)


@pytest.mark.parametrize("planned_reference", [False, True])
def test_flag_cuts_to_the_common_complete_range(interrupted, planned_reference) -> None:
    bag, record = interrupted
    n = STOP - AHEAD
    with pytest.warns(TruncatedBagWarning) as caught:
        rec = read_bag(bag, allow_truncated=True, planned_reference=planned_reference)
    text = " ".join(str(w.message) for w in caught)
    assert f"common complete range 0..{n - 1}" in text
    assert f"/excitation/r1 {AHEAD}, /excitation/r2 {AHEAD}" in text
    assert "the plan has 12000 samples" in text
    assert rec.n_samples == n
    for field in ("y", "u", "r1", "r2"):
        got = np.asarray(getattr(rec, field))
        assert got.shape == (n, 2)
        np.testing.assert_array_equal(got, getattr(record, field)[:n])


def test_analyze_uses_every_complete_experiment(interrupted, tmp_path: Path) -> None:
    bag, _ = interrupted
    out = tmp_path / "r"
    ok = subprocess.run([RCRID, "analyze", str(bag), "-o", str(out), "--no-plots", "-q", "--allow-truncated"],
                        capture_output=True, text=True, timeout=600)
    assert ok.returncode == 0, ok.stderr[-3000:]
    summary = json.loads((out / "results.json").read_text())["summary"]
    assert summary["experiments_left_out"] == ["val_corner_r1x"]
    assert any(g.endswith(":x_far") for g in summary["validation_groups"])


def test_block_bag_of_an_interrupted_run(interrupted, tmp_path: Path) -> None:
    """The rig's block bag: /excitation/block runs lead_blocks (4) blocks, 1000 samples,
    ahead of /stage/block; the same error without the flag, the same cut with it."""
    _, record = interrupted
    lead = 4 * 250
    skip = {("/stage/block", k) for k in range(STOP - lead, STOP, 250)}
    bag = write_record(tmp_path / "stopped_blocks", record, skip=skip, blocks=True)
    with pytest.raises(IndexRangeMismatchError,
                       match=r"different index ranges: /stage/block 0\.\.9499, "
                             r"/excitation/block 0\.\.10499.*allow_truncated=True"):
        read_bag(bag)
    with pytest.warns(TruncatedBagWarning) as caught:
        rec = read_bag(bag, allow_truncated=True)
    text = " ".join(str(w.message) for w in caught)
    assert "common complete range 0..9499 (samples dropped: /excitation/block 1000)" in text, text
    for field in ("y", "u", "r1", "r2"):
        np.testing.assert_array_equal(np.asarray(getattr(rec, field)),
                                      getattr(record, field)[:STOP - lead], err_msg=field)
