# Parameters of every selftrig_ros node (the paper's case study). One section per node; the
# `/**/` prefix matches the node in any namespace. Floats keep their decimal point: ROS
# parameters are typed and 50 (integer) is not accepted for a double parameter.
# use_sim_time is an ordinary parameter: true here for every node but plant_sim, which owns sim
# time (it publishes /clock and refuses use_sim_time true). It cannot change at runtime.
#
# The control problem (gains, cost, noise, domain, tau_min, tau_max) is NOT spelled out here:
# particle_filter and trigger_controller load it from their `problem` parameter (a preset of
# config/problems/: paper, tradeoff; or a problem YAML path) plus `problem_set` overrides
# ("KEY=VALUE; KEY=VALUE", as `selftrig --set`). Their parameters k1, k2, k3, tau_min,
# e_w_half_width, nu_half_width, tau_max, tau_max_value still exist, but only as checks: one
# given here or with -p must agree with the problem, or the node refuses to start and names it.
# plant_sim has no `problem` parameter: keep its nu_half_width equal to the problem's
# (`selftrig graph --config/--set` passes it).

/**/plant_sim:
  ros__parameters:
    executor: events               # events (rclpy's EventsExecutor, half the CPU) | single (SingleThreadedExecutor)
    duration: 12.0                 # sim seconds; then the plant ends the run (exit 0)
    real_time_factor: 1.0          # sim seconds per wall second
    max_step: 0.05                 # largest wall interval credited to one tick [s]
    tick_period: 0.002             # wall period of the simulation tick [s]
    clock_rate: 100.0              # /clock rate [Hz sim]
    pose_rate: 50.0                # robot/pose rate [Hz sim]
    lockstep: true                 # hold sim time at each transmission until the controller answered
    catch_up: false                # lockstep: make up each hold's wall time (fleets at real time; see plant_sim)
    lockstep_timeout: 2.0          # wall seconds per lockstep wait
    reference_max_age: 0.02        # = 1 / reference_generator.rate
    fallback_interval: 0.1         # transmit after this long when no schedule arrived [s] (< every tau_max)
    watchdog_timeout: 0.5          # stop the robot when the command is this late [sim s]
    drop_probability: 0.0          # link loss probability per transmission
    seed: 2
    nu_half_width: [0.15, 0.15, 0.15]
    reference_noise_half_width: [0.15, 0.15]
    initial_pose: [0.0, -0.5, 0.0] # R1's initial world pose (x, y, theta)
    # the robots, each a namespace relative to the plant's; [""] = one robot in the plant's own
    # namespace (`selftrig graph --robots N` / fleet.launch.py set robot1 ... robotN)
    robots: [""]
    # hold t = 0 until these nodes matched every peer (nodes.readiness); the launchers add the recorder
    participants: ["reference_generator", "particle_filter", "trigger_controller"]
    # wall seconds to wait for the graph at t = 0: a fleet of 8 starts 25 processes, each controller
    # about 6 s of CPU (torch, the LMI table, the network); it took over 60 s on a 2-core machine
    startup_timeout: 180.0
    odometry_every: 5              # robot/odom + robot/path for viewers every 5th robot/pose sample (0: none)
    max_age: 5.0
    max_future: 0.05

/**/reference_generator:
  ros__parameters:
    executor: events
    use_sim_time: true
    rate: 50.0                     # [Hz sim]
    schedule_starts: [0.0, 1.83, 8.8]
    schedule_v: [1.0, 0.6, 2.0]
    schedule_w: [1.0, 0.15, 2.0]
    seed: 1
    disturbance_half_width: [0.15, 0.15]
    disturbance_period: 0.5
    horizon: 3600.0
    initial_pose: [0.0, 0.0, 0.0]
    odometry_every: 5              # reference/odom + reference/path for viewers every 5th sample (0: none)

/**/particle_filter:
  ros__parameters:
    executor: events
    use_sim_time: true
    problem: paper                 # preset (paper | tradeoff) or problem YAML path
    problem_set: ""                # e.g. "noise.nu_half_width=[0.1, 0.1, 0.1]"
    n_particles: 1000
    resample_threshold: 0.5
    resampler: systematic
    soft_edge: 0.02
    roughening: 0.2
    reinit_log_likelihood: -18.0
    seed: 3
    publish_particles: false
    particles_max: 200
    command_wait: 0.5
    max_age: 5.0
    max_future: 1.0                # [sim s] the clock may lag data by lost /clock samples (nodes.gate)

/**/trigger_controller:
  ros__parameters:
    executor: events
    use_sim_time: true
    problem: paper                 # preset (paper | tradeoff) or problem YAML path; tau_max is part of it
    problem_set: ""                # e.g. "tau_max=constant:0.3; cost.sampling_cost=5"
    policy: adp                    # adp | tau_max | periodic | event (runtime: ros2 param set)
    sampling_cost: -1.0            # S per transmission; < 0 = the problem's (runtime: ros2 param set)
    model_path: ""                 # "" = the network in the models dir whose card matches the problem
    fallback: none                 # none | tau_max (run tau_max when the adp model is unusable)
    period: 0.3                    # periodic policy [s] (runtime)
    event_sigma: 0.5               # event policy (runtime)
    event_epsilon: 0.05            # event policy (runtime)
    transmit_at_reference_changes: false   # also transmit at each reference change (runtime; not the paper's scheme)
    reference_changes: [1.83, 8.8] # [sim s] = reference_generator's schedule_starts after 0 (runtime)
    max_age: 5.0
    max_future: 1.0                # [sim s] the clock may lag data by lost /clock samples (nodes.gate)

/**/robot_bridge:                 # in place of plant_sim, for a robot that publishes nav_msgs/Odometry
  ros__parameters:
    executor: events
    use_sim_time: true             # the simulator's /clock; false on a real robot (wall clock)
    odom_topic: "odom"
    robot_cmd_topic: "diff_drive_controller/cmd_vel"
    odom_max_age: 0.5              # [s]
    fallback_interval: 0.1         # [s]
    participants: ["reference_generator", "particle_filter", "trigger_controller"]
    startup_timeout: 180.0
    max_age: 5.0
    max_future: 1.0                # [sim s] the clock may lag data by lost /clock samples (nodes.gate)

/**/recorder:
  ros__parameters:
    use_sim_time: true             # log times in sim time; bag_path (and topics) come from the launcher
    executor: events               # as the nodes (half the CPU: it keeps up after a stall, recorder.py)
