# The paper's filter: the AMCL settings of the TurtleBot3 the paper's robot ran, in
# nav2's names, for `maprecog run|evaluate --params params/turtlebot3-paper.yaml`.
#
# Source of every value: the TurtleBot3 ROS 1 navigation package's AMCL launch file
# (ROBOTIS-GIT/turtlebot3, branch noetic, turtlebot3_navigation/launch/amcl.launch),
# as listed in ../shared/worlds/README.md ("The robot and filter the paper used").
# ROS 1 names are given beside the nav2 ones where they differ.
#
# The paper's setup, its decision rule (the belief threshold alone) included:
#
#   maprecog evaluate --maps maps --scans scans --likelihood all \
#       --params params/turtlebot3-paper.yaml --decision-rule paper --min-fit -1000
#
# `--decision-rule paper` decides on the threshold alone; `--min-fit -1000` makes
# the same choice explicit for the maprecog rule (every scan counts as explained).
amcl:
  ros__parameters:
    # Particle filter.
    min_particles: 500
    max_particles: 3000
    pf_err: 0.02  # ROS 1: kld_err
    resample_interval: 1
    recovery_alpha_slow: 0.0
    recovery_alpha_fast: 0.0
    # The update gates, as the launch file sets them (0.2 m, 0.2 rad = 11.5 deg; the
    # paper's text gives 0.2 m or 30 deg, maprecog's default update_min_a).
    update_min_d: 0.20
    update_min_a: 0.20
    # maprecog's extensions switched off: a fixed budget of min..max particles on
    # every map, as nav2 and the paper's robot have, not one scaled by free area.
    particles_per_m2: 0.0
    initial_particles_per_m2: 0.0
    # Laser model (LDS-01: 0.12-3.5 m).
    laser_model_type: likelihood_field
    laser_max_range: 3.5
    max_beams: 180  # ROS 1: laser_max_beams
    z_hit: 0.5  # ROS 1: laser_z_hit
    z_short: 0.05  # ROS 1: laser_z_short
    z_max: 0.05  # ROS 1: laser_z_max
    z_rand: 0.5  # ROS 1: laser_z_rand
    sigma_hit: 0.2  # ROS 1: laser_sigma_hit
    lambda_short: 0.1  # ROS 1: laser_lambda_short
    laser_likelihood_max_dist: 2.0
    # Motion model.
    robot_model_type: differential  # ROS 1: odom_model_type diff
    alpha1: 0.1  # ROS 1: odom_alpha1
    alpha2: 0.1  # ROS 1: odom_alpha2
    alpha3: 0.1  # ROS 1: odom_alpha3
    alpha4: 0.1  # ROS 1: odom_alpha4
