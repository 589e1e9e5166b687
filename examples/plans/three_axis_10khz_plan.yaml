# rcrid plan for a three-axis stage at 10 kHz (examples/plants/three_axis_10khz.yaml; 37.5 s).
# Identification: one experiment per force channel r1_x, r1_y, r1_z (the same phases,
# seed 1) on every line 2..1500 Hz of a 5000-sample (0.5 s) period, 1 transient + 4 steady
# periods. Validation on the conditions nominal and shifted: the odd bins of a 10000-sample
# (1 s) period up to Nyquist (2 Hz spacing, off the identification lines; 6 lines per
# half-power bandwidth of the 650 Hz mode), 1 transient + 4 periods.
name: three_axis_10khz
description: three coupled axes at 10 kHz, identification plus validation on two conditions
sample_time: 0.0001
axes: [x, y, z]
period_samples: 5000
validation_conditions: [nominal, shifted]
experiments:
- name: id_r1x
  purpose: identification
  condition: nominal
  excite: [r1_x]
  grid: {type: all, f_min: 2.0, f_max: 1500.0}
  amplitude: {type: flat, rms: 5.0}
  periods: 4
  transient_periods: 1
  seed: 1
- name: id_r1y
  purpose: identification
  condition: nominal
  excite: [r1_y]
  grid: {type: all, f_min: 2.0, f_max: 1500.0}
  amplitude: {type: flat, rms: 5.0}
  periods: 4
  transient_periods: 1
  seed: 1
- name: id_r1z
  purpose: identification
  condition: nominal
  excite: [r1_z]
  grid: {type: all, f_min: 2.0, f_max: 1500.0}
  amplitude: {type: flat, rms: 5.0}
  periods: 4
  transient_periods: 1
  seed: 1
- name: val_nominal_r1x
  purpose: validation
  condition: nominal
  excite: [r1_x]
  period_samples: 10000
  grid:
    type: bands
    bands:
    - {f_min: 0.0, f_max: 5000.0, every: 2, offset: 1}
  amplitude: {type: flat, rms: 5.0}
  periods: 4
  transient_periods: 1
  seed: 11
- name: val_nominal_r1y
  purpose: validation
  condition: nominal
  excite: [r1_y]
  period_samples: 10000
  grid:
    type: bands
    bands:
    - {f_min: 0.0, f_max: 5000.0, every: 2, offset: 1}
  amplitude: {type: flat, rms: 5.0}
  periods: 4
  transient_periods: 1
  seed: 11
- name: val_nominal_r1z
  purpose: validation
  condition: nominal
  excite: [r1_z]
  period_samples: 10000
  grid:
    type: bands
    bands:
    - {f_min: 0.0, f_max: 5000.0, every: 2, offset: 1}
  amplitude: {type: flat, rms: 5.0}
  periods: 4
  transient_periods: 1
  seed: 11
- name: val_shifted_r1x
  purpose: validation
  condition: shifted
  excite: [r1_x]
  period_samples: 10000
  grid:
    type: bands
    bands:
    - {f_min: 0.0, f_max: 5000.0, every: 2, offset: 1}
  amplitude: {type: flat, rms: 5.0}
  periods: 4
  transient_periods: 1
  seed: 12
- name: val_shifted_r1y
  purpose: validation
  condition: shifted
  excite: [r1_y]
  period_samples: 10000
  grid:
    type: bands
    bands:
    - {f_min: 0.0, f_max: 5000.0, every: 2, offset: 1}
  amplitude: {type: flat, rms: 5.0}
  periods: 4
  transient_periods: 1
  seed: 12
- name: val_shifted_r1z
  purpose: validation
  condition: shifted
  excite: [r1_z]
  period_samples: 10000
  grid:
    type: bands
    bands:
    - {f_min: 0.0, f_max: 5000.0, every: 2, offset: 1}
  amplitude: {type: flat, rms: 5.0}
  periods: 4
  transient_periods: 1
  seed: 12
