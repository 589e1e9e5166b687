# rcrid plan for a single-axis stage at 1 kHz (examples/plants/siso_1khz.yaml; 46 s).
# Identification: r1_x on every line 1..400 Hz of a 1000-sample (1 s) period, 2 transient
# + 4 steady periods. Validation on the conditions nominal and shifted: a 4000-sample (4 s)
# period, lines at 1 Hz spacing up to Nyquist off the identification lines (every 4th bin,
# offset 2), plus a zoom band 100-140 Hz at 0.5 Hz spacing around the 120 Hz mode (half-power
# bandwidth 2.4 Hz: about 5 lines), 1 transient + 4 periods.
name: siso_1khz
description: SISO stage at 1 kHz, identification plus validation on two conditions
sample_time: 0.001
axes: [x]
period_samples: 1000
validation_conditions: [nominal, shifted]
experiments:
  - name: id_r1x
    purpose: identification
    condition: nominal
    excite: [r1_x]
    grid: {type: all, f_min: 1.0, f_max: 400.0}
    amplitude: {type: flat, rms: 0.5}
    periods: 4
    transient_periods: 2
    seed: 1
  - name: val_nominal_r1x
    purpose: validation
    condition: nominal
    excite: [r1_x]
    period_samples: 4000
    grid:
      type: bands
      bands:
        - {f_min: 0.0, f_max: 500.0, every: 4, offset: 2}
        - {f_min: 100.0, f_max: 140.0, every: 2, offset: 1}
    amplitude: {type: flat, rms: 0.5}
    periods: 4
    transient_periods: 1
    seed: 11
  - name: val_shifted_r1x
    purpose: validation
    condition: shifted
    excite: [r1_x]
    period_samples: 4000
    grid:
      type: bands
      bands:
        - {f_min: 0.0, f_max: 500.0, every: 4, offset: 2}
        - {f_min: 100.0, f_max: 140.0, every: 2, offset: 1}
    amplitude: {type: flat, rms: 0.5}
    periods: 4
    transient_periods: 1
    seed: 12
