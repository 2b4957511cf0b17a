# The physical cell: UR3e + Robotiq EPick + two RealSense D405 on the tool.
# Same keys as sim.yaml; only the device types and their connection settings differ.
name: real

arm:
  type: ur3e_rtde
  host: 192.168.1.10          # the UR controller; enable Remote Control on the teach pendant
  frequency_hz: 500           # the e-series controller rate
  watchdog_hz: 10             # controller stops the arm after 100 ms without a word from us
  connect_timeout_s: 5
  limits:
    max_speed_m_s: 0.05       # 5x the 0.01 m/s servo speed; 1/20 of the UR3e's 1 m/s
    max_angular_speed_rad_s: 0.2
    max_acceleration_m_s2: 0.25   # ur_rtde's speedL default: gentle, the product hangs on suction
    move_speed: 0.10          # lift, lower, transfer; slow enough for a suction grip of 0.3 kg
    move_acceleration: 0.5
    command_horizon_s: 0.5    # one 2 Hz control period: the box is enforced over it
    workspace:                # both boxes and supplies with 25 mm to spare; the arm never leaves it
      min_m: [-0.25, 0.08, 0.03]
      max_m: [0.30, 0.36, 0.30]

gripper:
  type: epick
  transport: rtu_tcp          # RS-485 on the tool flange, forwarded by the UR RS-485 URCap
  host: 192.168.1.10
  port: 54321
  unit_id: 9
  timeout_s: 0.5
  activation_timeout_s: 5
  grip_pressure_kpa: 22       # absolute kPa: ~78 kPa vacuum, enough for 0.3 kg on two pads
  min_vacuum_kpa: 80          # object counted as held below 80 kPa absolute
  grip_timeout_s: 1.0
  poll_hz: 5                  # keep-alive; the EPick faults after 1 s without traffic

cameras:
  hand:
    type: d405
    serial: "130322270001"    # replace with the serial printed on the camera (ihvs doctor lists them)
    width: 1280
    height: 720
    fps: 30
    exposure: 8500            # microseconds; locked, so the latent does not drift with the light
    gain: 16
    white_balance: 4600
  inhand:
    type: d405
    serial: "130322270002"
    width: 1280
    height: 720
    fps: 30
    exposure: 8500
    gain: 16
    white_balance: 4600

control:
  rate_hz: 2                  # the paper's control rate
  gain_per_s: 1.2             # u = K (x_g - x_t); K / rate = 0.6 < 1: no overshoot
  max_speed_m_s: 0.01         # per axis, the paper's action range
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
