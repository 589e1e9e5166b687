# Weighting filters of the control criterion J(P, C) = || W T(P, C) V ||_inf (paper (1)),
# W = diag(Wy, Wu), V = diag(V2, V1). Read by rcrid_nodes.weights.Weights.from_yaml.
#
# loop_shaping: Wy = W2, Wu = W1^-1, V2 = W2^-1, V1 = W1 (BRIEF section 1), so that
#   J = || T(W2 P W1, W1^-1 C W2^-1) ||_inf.
#   W2 = output_scale * I (constant, 1/m).
#   W1 = diag over axes of K (s + 2 pi boost.zero_hz)/(s + 2 pi boost.pole_hz)
#                        * (s/(2 pi lead.zero_hz) + 1)/(s/(2 pi lead.pole_hz) + 1),
#   Tustin-discretised at 2.5 kHz (prewarped at crossover_hz); K makes
#   |W2 P_nom W1| = 1 at crossover_hz, with P_nom the ZOH of 1/(mass_kg s^2)
#   (engineering data only, not the simulated truth). All factors are bistable.
# These are the same numbers as rcrid_nodes.weights.DEFAULT_LOOP_SHAPING (a test checks it).
#
# Alternative: replace loop_shaping by
#   explicit:
#     Wy: {diag: [{zeros_hz: [..], poles_hz: [..], gain: g}, {...}]}   # continuous, Tustin
#     Wu: {A: [[..]], B: [[..]], C: [[..]], D: [[..]]}                  # discrete, dt = 4e-4
#     V2: ...
#     V1: ...
# Every weight is checked to be stable, biproper and inversely stable; otherwise loading
# fails with an error naming the weight.
loop_shaping:
  mass_kg: [20.0, 20.0]     # nominal moving mass per axis [kg]
  crossover_hz: 90.0        # target bandwidth of the shaped loop (paper Section V-A)
  output_scale: 1.0e+6      # W2 [1/m]: positions weighted in micrometres
  boost: {zero_hz: 9.0, pole_hz: 0.9}    # low-frequency boost, 20 dB at DC
  lead: {zero_hz: 30.0, pole_hz: 270.0}  # phase lead around the crossover
