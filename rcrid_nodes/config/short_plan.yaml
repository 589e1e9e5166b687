# Short plan for tests (3500 samples, 1.4 s of sim time): one identification experiment on
# a 500-sample period and one validation experiment on another operating condition, so a
# condition switch happens mid-run.  Format: docs/design.md, "Plan".
name: short
description: short rig test plan
sample_time: 0.0004
period_samples: 500
experiments:
  - name: id_r1x
    purpose: identification
    condition: nominal
    excite: [r1_x]
    signs: [1]
    grid: {type: all, f_min: 5.0, f_max: 1000.0}
    amplitude: {type: flat, rms: 2.0}
    periods: 2
    transient_periods: 1
    seed: 1
  - name: val_x_far_r1y
    purpose: validation
    condition: x_far
    excite: [r1_y]
    signs: [1]
    period_samples: 1000
    grid: {type: odd, f_min: 2.5, f_max: 1000.0}
    amplitude: {type: flat, rms: 2.0}
    periods: 1
    transient_periods: 1
    seed: 2
