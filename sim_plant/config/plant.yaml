# Parameters of the simulated wafer stage (sim_plant.model), ROS 2 parameter-file format.
# The wildcard applies them to the plant node whatever its name or namespace.
#
# The operating-condition schedule and the sample count are NOT set here: the plant takes
# them from the resolved plan on /experiment/plan (docs/design.md, lockstep protocol).
# Known operating conditions (stage positions, sim_plant.model.CONDITIONS):
#   nominal  stage centred
#   x_far    stage at the far end of x: flexible modes shifted by -3 % / +2 %, coupling x1.6
#   y_far    stage at the far end of y: flexible modes shifted by +3 % / -2 %, coupling x0.5
#   corner   stage in a corner: flexible modes shifted by -4 % / -3 %, coupling x2.2
# (sim_plant/sim_plant/model.py documents the full mode table.)
/**:
  ros__parameters:
    # White Gaussian measurement noise on each position channel y_x, y_y [m]
    # (interferometer noise floor, 2 nm). Must equal NoiseConfig.measurement_std.
    measurement_std: 2.0e-9
    # White Gaussian force disturbance added to each input channel u_x, u_y [N]
    # (amplifier noise, cable forces). Must equal NoiseConfig.disturbance_std.
    disturbance_std: 0.02
    # Seed of the noise streams: block b of samples is drawn from
    # numpy.random.default_rng([seed, b]), so every run with the same seed is identical.
    seed: 0
