# kst-controller against the local simulator (kst-fake-robot --clock lockstep).
# Every key is optional; the values below are the defaults unless marked. Relative paths are
# resolved against this file's folder. See README "Configuration" for every key.

robot:
  host: 127.0.0.1          # the simulator; a real cabinet is e.g. 172.31.1.147
  port: 30001
  model: iiwa7_r800
  connect_timeout: 3.0     # s
  reply_timeout: 3.0       # s, ordinary calls
  motion_timeout: 120.0    # s, PTP completion
  servo_settle: 0.0        # s after the servo start ack (0.3 on a real robot; lockstep needs none)
  ptp_rel_vel: 0.2         # share of the joint speed limits for PTP moves
  home: trajectory-start   # or a posture name of the model (rehab, transport, ...) or 7 angles

control:
  period: 0.0333333333     # s, 30 Hz as in the paper
  pace: asap               # lockstep simulator on loopback: no waiting (realtime on a robot)
  reply_timeout_periods: 15 # a servo reply later than 15 periods (0.5 s) aborts the iteration;
                            # lockstep periods are not wall time, a robot config uses 3
  overrun_fraction: 0.1
  realtime_priority: null  # SCHED_FIFO priority (1-99) of the control thread while it streams;
                           # null keeps the normal policy (the lab unit uses 20)

session:
  trajectory: circle       # circle | drinking | a trajectory YAML/NPZ file
  law: uchailc             # uchailc | mfailc
  iterations: 10
  initial_input: desired   # desired | posture (the paper's constant u_1)
  converge_max_error_rate: null
  converge_max_abs_error_rad: null

safety:
  position_margin_deg: 5.0
  velocity_fraction: 0.5
  tracking_error_max_rad: 0.25
  guard_policy: saturate   # saturate | refuse
  rate_floor_rad: 0.05

service:
  socket: ../runs/sim/control.sock
  state_dir: ../runs/sim/state

telemetry:
  mode: "off"              # off | spawn | connect | serve | save

logging:
  level: info

laws:
  # The paper's robot parameters (Section IV-B), with one change: the uncertainty compensation
  # (12), (16), (18), (19) is off. On the simulated arm its estimate drifts and UCHAILC diverges
  # after about 8 iterations (README "Results"); `compensation: true` is the paper's law.
  uchailc:
    beta1: 0.9
    beta2: 0.6
    beta3: 0.6
    beta4: 0.9
    delta1: 0.01
    delta2: 0.02
    delta3: 0.02
    delta4: 0.01
    alpha: [0.5, 0.3, 0.2]
    mu: [0.5, 0.3, 0.2]
    phi1: 1.0
    psi1: 0.75
    shift: 0
    compensation: false
  # MFAILC at UCHAILC's step sizes (eta = beta2, mu = delta2, rho = beta4, lam = delta4).
  mfailc:
    eta: 0.6
    mu: 0.02
    rho: 0.9
    lam: 0.01
    phi1: 1.0
    shift: 0
