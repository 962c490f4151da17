# pam_rt daemon configuration: the digital twin instead of the rig.
# Loaded by pam_rt.settings.load_settings (schema: pam_rt/settings/). Relative paths
# resolve against the repository root. Units are in the key names: rad (0 = horizontal,
# positive up), bar gauge, s, Hz, us.

schema: pam-rt.config/1
calibration_dir: ../calibration   # muscle/valve/sensors/mechanism.yaml of the (simulated) rig

loop:
  rate_hz: 1000.0                 # fixed-rate loop, Hz; the controller's sample time must match
  spin_us: 0.0                    # busy-wait this long before each deadline (0 = sleep only), us
  late_policy: skip               # missed slots are skipped and counted, never caught up
  overrun_budget: 5               # consecutive overruns -> safe stop (FAULT)
  max_gap_s: 0.25                # a longer stall (skipped slots included) while controlling -> FAULT TIMING_GAP, s
  grace_s: 1.0                    # start-up grace: overruns counted but not charged, s
  ring_capacity: 65536            # telemetry ring, records (65 s at 1 kHz)
  hist_bin_us: 1.0                # timing histogram bin width, us
  hist_bins: 5000                 # bins (5 ms range; the exact max is kept separately)
  status_every_ticks: 10          # status block refresh, ticks
  virtual_speed: 1.0              # hal.sim.clock virtual only: x real time (0 = flat out)
                                  # paced (0 < speed <= 10): the loop sleeps between ticks and
                                  # takes rt: as in real time; flat out: default scheduler

rt:
  priority: 80                    # SCHED_FIFO priority of the control process (0 = don't)
  cpu: 1                          # pin the loop to this CPU (null = no pinning); the twin
                                  # process then keeps off it (measured: fewer overruns)
  mlock: true                     # mlockall(MCL_CURRENT|MCL_FUTURE)
  gc_freeze: true                 # gc.freeze() + gc.disable() before the loop
  cpu_dma_latency_us: 0           # hold /dev/cpu_dma_latency at 0 us (null = leave it)
  lock_required: false            # false: run degraded (and say so) when the OS refuses

# Required, every key: the supervisor's limits (a file without them is refused, never
# run on defaults).
safety:
  angle_min_rad: 0.05             # soft limits inside 0..pi/2; STOPPING ramps down to min
  angle_max_rad: 1.45
  angle_margin_rad: 0.1           # measured angle beyond max + margin -> FAULT
  pressure_max_bar: 5.0           # measured pressure above this -> FAULT, bar gauge
  tracking_error_max_rad: 0.8     # |r - theta| while TRACKING above this -> FAULT (the paper's
                                  # 1-DOF design lags up to 0.53 rad on its climb)
  stop_speed_rad_s: 0.3           # STOPPING ramp speed
  stop_vent_s: 0.5                # vent at the safe voltage this long, then IDLE
  stop_timeout_s: 15.0            # STOPPING unfinished after this long -> IDLE (safe) anyway
  # actuation supervision (closed loop): the valve command out of its dead band (>= deflection
  # from centre) and the pressure not moving by response in the commanded direction within
  # time of it, with the pressure error on that side beyond error -> FAULT ACTUATION
  # (supply loss, stuck valve, leak)
  actuation_deflection_V: 0.3     # V
  actuation_response_bar: 0.1     # bar
  actuation_time_s: 0.2           # s, counted from when the command left the dead band
  actuation_error_bar: 0.1        # bar (healthy runs stay below 0.04)
  stale_input_s: 0.02             # both raw inputs repeating exactly this long -> FAULT STALE_INPUT
  recovery_timeout_s: 20.0        # RESET above angle_max_rad: vent back inside within this, s

# Required, with `controller` (outer hinf) or `pid` and all its gains (outer pid).
control:
  # H-inf LSDP controller (Ts = 1 ms). The twin's default is the fast design (W1 = 1 +
  # 40/s) with scheduled feedforward (the best measured configuration, README "Tracking");
  # the paper's own 1-DOF design is config/controllers/paper_M8_1000hz.yaml, feedforward none.
  controller: controllers/fast_M1_w40_1000hz.yaml
  model_set: ../calibration/model_set.yaml  # the paper's Table 3 (scheduled feedforward)
  outer: hinf                     # hinf | pid
  feedforward: scheduled          # none | nominal | scheduled
  feedforward_hysteresis: true    # scheduled only: also cancel the muscle's hysteresis force
  feedforward_hysteresis_gain: 0.5  # ... this fraction of it (1 over-leads a strong muscle)
  pressure_min_bar: 0.0           # outer bounds of the pressure demand (anti-windup), bar gauge
  pressure_max_bar: 4.0
  slack_limit: true               # demand >= the muscle's slack pressure at the angle - margin
  slack_margin_bar: 0.05          # how far below the slack pressure the demand may go, bar
  supply_margin_bar: 0.1          # the demand stays this far below the supply pressure, bar
  ks_conditioning: 0.7            # Ks anti-windup: fraction of Hanus back-calculation, 0..1
  pressure_gain_per_s: 30.0       # inner FL loop gain Kp (eq. 12), 1/s (a host stall holds
                                  # the valve: the higher Kp, the more a held command moves p)
  pressure_integral_per_s: 15.0   # its integral action 1/Ti (valve offset, leakage), 1/s;
                                  # damping ratio sqrt(Kp Ti) / 2 = 0.71 (40 and 80 gave
                                  # 0.35: it rang at 9 Hz with the arm, docs/lsdp.md)
  flux_floor_bar: 0.02            # flow inversion floor near atmosphere, bar
  damping_bar_s_per_rad: 0.05     # active damping: demand -= this x (omega_est - r'), bar s/rad
                                  # (the arm's ~4 Hz mode once the muscle's friction slides;
                                  # 0.06 rings with a strong muscle at 250 Hz)
  damping_fade_bar: 0.4           # below this pressure the damping fades to 0 at atmosphere, bar
  stall_guard_s: 0.002            # after a host stall, this long the inner loop's gain is
                                  # <= 1/stall (a held correction does not overshoot), s
  velocity_cutoff_hz: 35.0        # angle-velocity estimator cut-off, Hz (the damping needs
                                  # little lag at the arm's mode)
  velocity_damping: 0.8           # its damping ratio
  pid:                            # outer PID baseline (outer: pid)
    kp_bar_per_rad: 2.0
    ki_bar_per_rad_s: 12.0
    kd_bar_s_per_rad: 0.05
    derivative_filter_rad_s: 60.0
    tt_s: 0.1                     # anti-windup tracking time constant, s
  trajectory:                     # what a trajectory may ask (checked by the manager)
    angle_min_rad: 0.05
    angle_max_rad: 1.45
    max_velocity_rad_s: 2.0
    max_accel_rad_s2: 10.0
    max_duration_s: 600.0

hal:
  backend: sim                    # sim | daqmx
  sim:
    # realtime: the twin runs in its own process (pam_rt.runtime.simproc) so that it
    # outlives a killed control process, like the hardware does. virtual: lockstep, in
    # process, for tests.
    clock: realtime
    seed: 0                       # sensor noise seed
    initial_angle_rad: 0.0        # the joint starts hanging at the lower stop
    max_substep_s: 0.001          # longest integrator substep, s
    max_advance_s: 0.1            # realtime: most plant time one update may advance, s
    priority: 70                  # realtime: SCHED_FIFO priority of the twin process, below
                                  # rt.priority (0 = default scheduler): it plays hardware
    frozen_twin_wait_s: 0.15      # realtime: a read finding the twin process frozen by the host
                                  # waits this long for its next sample, as the rig's hardware
                                  # read blocks (0 = never), s; below loop.max_gap_s
    frozen_twin_after_s: 0.005    # realtime: ... once its sample is this old, s (a shorter
                                  # hiccup only ages the sample); below safety.stale_input_s
    perturb:                      # deviations of the simulated rig from its calibration
      force_scale: 1.0            # x muscle force map
      friction_scale: 1.0         # x viscous and Coulomb friction
      valve_area_scale: 1.0       # x valve effective areas
      valve_offset_V: 0.0         # valve null offset, V: the spool's mid position at centre_V + this
      leakage_scale: 1.0          # x valve mid-position leakage band (flow.underlap_frac)
      supply_bar: null            # supply pressure override, bar gauge (null = valve.yaml)
    io:                           # simulated USB I/O time of each read and write (sim_io)
      enabled: false              # off: the twin answers at once (config/sim_usb.yaml: on)

daemon:
  socket: ""                      # "" = $RUNTIME_DIRECTORY/pam-rt.sock, else /run/pam-rt/pam-rt.sock
  state_dir: ""                   # "" = $STATE_DIRECTORY, else /var/lib/pam-rt
  allowed_users: []               # SO_PEERCRED peers allowed besides root and the daemon's user
  allowed_groups: [pam-rt]
  max_message_bytes: 65536        # largest request line, bytes
  max_clients: 64                 # clients served at once (beyond: abort/stop/status only)
  client_idle_s: 10.0             # close a connection idle this long, s
  client_request_s: 5.0           # a request line must arrive within this, s
  drain_interval_s: 0.02          # telemetry ring -> recorder, s
  run_tail_s: 0.25                # a run records this long after TRACKING/STOPPING ends, s
  ack_timeout_s: 2.0              # mailbox acknowledgement timeout, s
  start_timeout_s: 20.0           # control process start-up limit, s
  shutdown_timeout_s: 5.0         # wait for the control process to exit, s
  twin_substep_us: null           # twin process inner step, us (null = 250 us)
  notify_status_interval_s: 1.0   # sd_notify STATUS= refresh, s
