# rcrid identification pipeline options (rcrid_nodes.pipeline.PipelineConfig).
# `rcrid analyze --config FILE`, or the identification node's `config` parameter.
# Unknown keys are refused; every value is range-checked.
order: 8                    # McMillan degree n of P^ (paper: 8 = 2 rigid-body modes + 2 resonances)
rigid_body_poles: null      # poles fixed at z = 1; null = 2 per axis (a double integrator per axis: 4 for x, y)
n_starts: 3                 # subspace initialisations of the fit
lawson_iterations: 10       # reweighting steps of the fit towards the H-infinity criterion (10)
confidence: 0.95            # confidence level of the FRF-noise accounting in gamma
weights_file: null          # YAML weights (config/weights.yaml format); null = default 90 Hz loop shaping
n_bound_frequencies: 2000   # log-spaced frequencies the gain-bound grid starts from
f_bounds_min: 0.5           # [Hz]
f_bounds_max: null          # [Hz], below the data's Nyquist frequency; null = Nyquist - 1 Hz (1249 Hz at 2.5 kHz)
bounds_rtol: 0.01           # envelopes (valid on every interval of the grid) within 1 % of the line values
bounds_max_points: 40000    # cap on the refined bound grid
