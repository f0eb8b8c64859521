# A robot of three DSDM joints, one driver process and one sim process for all of them
# (README, "A robot: several actuators per process"). Both nodes read this file:
#   install/dsdm_sim_node/lib/dsdm_sim_node/node --ros-args -r __ns:=/arm \
#       -p sim.pacing:=realtime --params-file config/dsdm_robot.yaml
#   install/dsdm_driver/lib/dsdm_driver/node --ros-args -r __ns:=/arm \
#       -p driver.pacing:=realtime --params-file config/dsdm_robot.yaml
# Every parameter not set here comes from the node's params_file (config/dsdm_prototype.yaml);
# the unprefixed values below are every joint's, <joint>.<section>.<key> one joint's.
/**:
  ros__parameters:
    actuators: [shoulder, elbow, wrist]
    elbow:
      plant:
        r1: 30.0                 # [-] the elbow's own HS ratio (1:30; the model's and the sim's)
    driver:
      # a robot's rates: dsdm/state per joint at 100 Hz, and at every phase change (no
      # transition is missing); joint_states, the ros2_control states and the efforts keep
      # theirs. At 1000 Hz (the single actuator's default: every cycle, what a bag of a 16 ms
      # shift wants) the state publication is a fifth of the driver's CPU on a 3-joint robot.
      state_rate: 100.0          # [Hz]
      # realtime: every thread of the driver on CPU 1, of the sim on CPU 0, so that each
      # process's threads (loop, sender, the middleware's reception) wake each other on their
      # own CPU: 20-30 % less CPU for the pair on this 2-vCPU machine (README, "Benchmarks").
      # On a robot computer: the core you isolated for the driver (isolcpus); "" = as started.
      cpu_affinity: "1"          # [CPU list]
    sim:
      truth_rate: 0.0            # [Hz] no dsdm/sim/truth (ground truth: only tests read it)
      cpu_affinity: "0"          # [CPU list] realtime: the sim's threads (real hardware: no sim)
