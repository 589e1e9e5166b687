"""Pipeline configuration: the packaged file equals the defaults; bad values are named."""

from __future__ import annotations

from pathlib import Path

import pytest

from rcrid_nodes.pipeline import PipelineConfig, PipelineError

CONFIG = Path(__file__).resolve().parents[1] / "rcrid_nodes" / "config" / "pipeline.yaml"


def test_packaged_config_is_the_default():
    assert PipelineConfig.from_yaml(CONFIG) == PipelineConfig()


@pytest.mark.parametrize(
    ("d", "match"),
    [
        ({"ordr": 8}, r"unknown keys \['ordr'\]"),
        ({"order": 2, "rigid_body_poles": 4}, "order: 2 is below rigid_body_poles = 4"),
        ({"order": 8.0}, "order: must be an integer"),
        ({"confidence": 1.5}, r"confidence: must be in \(0, 1\)"),
        ({"f_bounds_max": 0.1}, "need 0 < f_bounds_min < f_bounds_max, got 0.5, 0.1"),
        ({"n_bound_frequencies": True}, "n_bound_frequencies: must be an integer"),
    ],
)
def test_bad_config_is_named(d, match):
    with pytest.raises(PipelineError, match=match):
        PipelineConfig.from_dict(d)


def test_bounds_range_and_rigid_body_poles_follow_the_data():
    """f_bounds_max below the data's Nyquist; defaults: Nyquist - 1 Hz and 2 poles per axis."""
    cfg = PipelineConfig()
    assert cfg.f_bounds_max_for(4e-4) == 1249.0  # the 2.5 kHz default before issue 11
    assert cfg.f_bounds_max_for(1e-3) == 499.0
    assert cfg.f_bounds_max_for(1e-4) == 4999.0
    assert [cfg.rigid_body_poles_for(n) for n in (1, 2, 3)] == [2, 4, 6]
    assert PipelineConfig(rigid_body_poles=3).rigid_body_poles_for(2) == 3
    with pytest.raises(PipelineError, match=r"f_bounds_max < 1250 Hz \(the Nyquist frequency of "
                       r"the data, Ts = 0.0004 s\), got 0.5, 2000.0"):
        PipelineConfig(f_bounds_max=2000.0).f_bounds_max_for(4e-4)
    with pytest.raises(PipelineError, match=r"< 500 Hz"):
        PipelineConfig(f_bounds_max=1249.0).f_bounds_max_for(1e-3)


def test_config_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="pipeline config file not found"):
        PipelineConfig.from_yaml(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("order: [\n")
    with pytest.raises(PipelineError, match="not valid YAML"):
        PipelineConfig.from_yaml(bad)
