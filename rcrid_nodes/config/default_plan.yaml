# rcrid default experiment plan (format: docs/design.md, "Plan").
# Identification: one experiment per force channel (r1_x, r1_y) on the nominal condition,
# every line 1..1000 Hz of a 2500-sample (1 s) period, 1 transient + 4 steady periods.
# Validation: the odd lines of a 5000-sample period (0.5, 1.5, ... Hz: between the
# identification lines) under three operating conditions, 1 transient + 4 periods (3 degrees of freedom for
# the noise estimate of every validation line).
name: default
description: 2x2 closed-loop FRF identification plus offset-grid validation on 3 conditions
sample_time: 0.0004
period_samples: 2500
experiments:
  - name: id_r1x
    purpose: identification
    condition: nominal
    excite: [r1_x]
    signs: [1]
    grid: {type: all, f_min: 1.0, f_max: 1000.0}
    amplitude: {type: flat, rms: 2.0}
    periods: 4
    transient_periods: 1
    seed: 1
  - name: id_r1y
    purpose: identification
    condition: nominal
    excite: [r1_y]
    signs: [1]
    grid: {type: all, f_min: 1.0, f_max: 1000.0}
    amplitude: {type: flat, rms: 2.0}
    periods: 4
    transient_periods: 1
    seed: 1
  - {name: val_nominal_r1x, purpose: validation, condition: nominal, excite: [r1_x], signs: [1],
     period_samples: 5000, grid: {type: odd, f_min: 0.5, f_max: 1000.0},
     amplitude: {type: flat, rms: 2.0}, periods: 4, transient_periods: 1, seed: 2}
  - {name: val_nominal_r1y, purpose: validation, condition: nominal, excite: [r1_y], signs: [1],
     period_samples: 5000, grid: {type: odd, f_min: 0.5, f_max: 1000.0},
     amplitude: {type: flat, rms: 2.0}, periods: 4, transient_periods: 1, seed: 2}
  - {name: val_x_far_r1x, purpose: validation, condition: x_far, excite: [r1_x], signs: [1],
     period_samples: 5000, grid: {type: odd, f_min: 0.5, f_max: 1000.0},
     amplitude: {type: flat, rms: 2.0}, periods: 4, transient_periods: 1, seed: 3}
  - {name: val_x_far_r1y, purpose: validation, condition: x_far, excite: [r1_y], signs: [1],
     period_samples: 5000, grid: {type: odd, f_min: 0.5, f_max: 1000.0},
     amplitude: {type: flat, rms: 2.0}, periods: 4, transient_periods: 1, seed: 3}
  - {name: val_corner_r1x, purpose: validation, condition: corner, excite: [r1_x], signs: [1],
     period_samples: 5000, grid: {type: odd, f_min: 0.5, f_max: 1000.0},
     amplitude: {type: flat, rms: 2.0}, periods: 4, transient_periods: 1, seed: 4}
  - {name: val_corner_r1y, purpose: validation, condition: corner, excite: [r1_y], signs: [1],
     period_samples: 5000, grid: {type: odd, f_min: 0.5, f_max: 1000.0},
     amplitude: {type: flat, rms: 2.0}, periods: 4, transient_periods: 1, seed: 4}
