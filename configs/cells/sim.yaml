# The simulated cell: the same keys as real.yaml with every device of type sim, plus a 'sim'
# section for the world. Limits are the real cell's, so the sim refuses what the cell would.
name: sim

arm:
  type: sim
  limits:
    max_speed_m_s: 0.05       # 5x the 0.01 m/s servo speed; 1/20 of the UR3e's 1 m/s
    max_angular_speed_rad_s: 0.2
    max_acceleration_m_s2: 0.25   # ur_rtde's speedL default: gentle, the product hangs on suction
    move_speed: 0.10          # lift, lower, transfer
    move_acceleration: 0.5
    command_horizon_s: 0.5    # one 2 Hz control period: the box is enforced over it
    workspace:                # both products' boxes and supplies with 25 mm to spare
      min_m: [-0.25, 0.08, 0.03]
      max_m: [0.30, 0.36, 0.30]
  protective_stop_deviation_m: 0.004   # TCP behind its own reference: blocked or out of reach
  protective_stop_force_n: 25          # the UR force limit, set below the vacuum's ~40 N hold

gripper:
  type: sim
  grip_timeout_s: 1.0

cameras:
  hand:
    type: sim
    serial: SIM-HAND-01
    width: 424               # a D405 colour mode (16:9, its full 87 x 58 degree field of view);
    height: 240              # larger modes cost more render time than the 64 x 64 input gains
    fps: 30
  inhand:
    type: sim
    serial: SIM-INHAND-01
    width: 424
    height: 240
    fps: 30

control:
  rate_hz: 2
  gain_per_s: 1.2
  max_speed_m_s: 0.01
  tolerance_mm: 0.3
  converge_ticks: 2
  max_ticks: 40
  max_missed_deadlines: 3
  frame_timeout_s: 0.5         # while the arm servos a read waits at most half a period
  max_frame_delay_s: 0.1       # a frame later than this beyond the camera's usual latency is refused
  watch_hz: 10                 # gripper checks between ticks: a lost product stops the arm within 0.1 s
  max_displacement_mm: 100     # no model is trusted with a goal further than this
  retry:                       # only where safe; never after a protective stop or a lost connection
    frame_rereads: 1           # after one stale or late frame: stop, read again
    supply_regrips: 1          # after a failed grip or a drop at the supply: grip again

sim:
  timestep_s: 0.002           # 500 Hz, the UR e-series control rate
  seed: 0
  scene:
    filled: 1                 # one product pre-placed, as a worker leaves the box
    held: true                # the next one held above its slot (what 'ihvs snapshot' shows)
    held_offset_mm: 0
