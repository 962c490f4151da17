# pam_rt daemon configuration: the real rig (NI cDAQ-9178, NI 9269 valve output in slot 1,
# NI 9205 transducer inputs in slot 2, FESTO MPYE valve, DMSP-20 muscle).
# Loaded by pam_rt.settings.load_settings (schema: pam_rt/settings/; hal.daqmx:
# pam_rt/settings/daqmx.py). Relative paths resolve against the repository root.
# Units are in the key names: rad (0 = horizontal, positive up), bar gauge, V, s, Hz, us.
#
# Before the first run on a new PC: `pam-rt hw-check --config config/rig.yaml` (devices,
# slots, one reading of each sensor, read+write round-trip percentiles and the highest
# loop rate that leaves margin), then `pam-rt calibrate sensors`.

schema: pam-rt.config/1
calibration_dir: ../calibration   # muscle/valve/sensors/mechanism.yaml of this rig

loop:
  # Software-timed loop: every tick is one USB round trip for the read and one for the
  # write (C Series modules have no hardware-timed single point). Expected 0.2-2 ms per
  # read+write; 250 Hz (4 ms) keeps the p99.9 round trip under half the period with a
  # 2 ms worst case. Re-measure with `pam-rt hw-check` and change it here: the
  # controller's sample time must equal 1/rate_hz (a 250 Hz controller is required).
  rate_hz: 250.0
  spin_us: 0.0                    # busy-wait this long before each deadline (0 = sleep only), us
  late_policy: skip               # missed slots are skipped and counted, never caught up
  overrun_budget: 5               # consecutive overruns -> safe stop (FAULT)
  max_gap_s: 0.25                # a longer stall (skipped slots included) while controlling -> FAULT TIMING_GAP, s
  grace_s: 1.0                    # start-up grace: overruns counted but not charged, s
  ring_capacity: 65536            # telemetry ring, records (262 s at 250 Hz)
  hist_bin_us: 5.0                # timing histogram bin width, us
  hist_bins: 4000                 # bins (20 ms range; the exact max is kept separately)
  status_every_ticks: 5           # status block refresh, ticks (20 ms at 250 Hz)

rt:
  priority: 80                    # SCHED_FIFO priority of the control process (0 = don't)
  cpu: null                       # pin to this CPU (null = no pinning); isolate one on the rig PC
  mlock: true                     # mlockall(MCL_CURRENT|MCL_FUTURE)
  gc_freeze: true                 # gc.freeze() + gc.disable() before the loop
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
  controller: controllers/paper_M8_250hz.yaml   # designed for Ts = 4 ms (rate_hz above)
  model_set: ../calibration/model_set.yaml
  outer: hinf                     # hinf | pid
  feedforward: none               # none | nominal | scheduled
  pressure_min_bar: 0.0           # outer bounds of the pressure demand (anti-windup), bar gauge
  pressure_max_bar: 4.0
  slack_limit: true               # demand >= the muscle's slack pressure at the angle - margin
  slack_margin_bar: 0.05          # how far below the slack pressure the demand may go, bar
  ks_conditioning: 0.7            # Ks anti-windup: fraction of Hanus back-calculation, 0..1
  pressure_integral_per_s: 80.0   # inner loop integral action 1/Ti (valve offset, leakage), 1/s
  stall_guard_s: 0.004            # after a host stall, one tick with the inner gain <= 1/stall, s

hal:
  backend: daqmx                  # sim | daqmx
  daqmx:
    chassis: cDAQ1                # NI-DAQmx device name of the chassis (NI MAX / nilsdev)
    chassis_product_type: cDAQ-9178
    ao_module:                    # valve command output
      device: cDAQ1Mod1
      product_type: NI 9269
      slot: 1
    ai_module:                    # transducer inputs
      device: cDAQ1Mod2
      product_type: NI 9205
      slot: 2
    valve:                        # MPYE set-point input, 0..10 V (5 V = centre)
      physical_channel: cDAQ1Mod1/ao0
      min_V: 0.0                  # the channel itself refuses values outside min..max, V
      max_V: 10.0
    pressure:                     # SMC pressure transducer, 1-5 V (calibration/sensors.yaml)
      physical_channel: cDAQ1Mod2/ai0
      terminal_config: RSE        # RSE | NRSE | DIFF (DIFF pairs ai0 with ai8)
      min_V: 0.0                  # expected signal range: DAQmx picks the +-10 V range, V
      max_V: 10.0
    angle:                        # potentiometer on 10 V reference
      physical_channel: cDAQ1Mod2/ai1
      terminal_config: RSE
      min_V: 0.0
      max_V: 10.0
    timeout_s: 0.01               # per-tick read and write timeout, s
    safe_write_timeout_s: 0.5     # timeout of the safe writes on close/fault/fallback, s
    reset_retry_s: 5.0            # reset after a device loss: re-open within this window, s
    fallback_retry_s: 2.0         # manager's fallback safe write retries this long, s
    retry_interval_s: 0.05        # pause between retries, s
    safe_retry_interval_s: 1.0    # after a fault: at most one safe write per this to the dead device, s
    open_retry_s: 60.0            # start-up: wait this long for a lost/absent chassis to enumerate, s
    hw_check:
      cycles: 100000              # read+write cycles timed by `pam-rt hw-check`
      margin_frac: 0.5            # accept a rate only if the p99 tick (round trip + compute_us)
                                  # <= this x period and its stalls stay tolerable (see below)
      compute_us: 150.0           # the tick's work beside its I/O, added to each round trip, us
      max_overrun_rate_hz: 1.0    # overruns per s the rate's stalls may cost (with
                                  # loop.overrun_budget consecutive and loop.max_gap_s), 1/s
      candidate_rates_hz: [1000.0, 500.0, 400.0, 250.0, 200.0, 100.0, 50.0]

daemon:
  socket: ""                      # "" = $RUNTIME_DIRECTORY/pam-rt.sock, else /run/pam-rt/pam-rt.sock
  state_dir: ""                   # "" = $STATE_DIRECTORY, else /var/lib/pam-rt
  allowed_users: []
  allowed_groups: [pam-rt]
  max_message_bytes: 65536
  client_idle_s: 10.0             # close a connection that sends nothing this long, s
  client_request_s: 5.0           # a request line must be complete within this, s
  start_timeout_s: 90.0           # control process start-up limit, s: above hal.daqmx.open_retry_s
                                  # (the loop waits that long for a chassis still enumerating)
