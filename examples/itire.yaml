# itire configuration: works as-is with the simulator's default node
#   itire simulate --scenario paper-test-1 --bus virtual:itire-demo   (publishes node 0)
#   itire estimate --input capture.blf --config examples/itire.yaml   (replays a recording)
# Validated at start-up; every error names its key path (e.g. "bus.bitrate: Input should be a valid
# integer, got 'fast'"). `itire config check FILE` validates without starting; `itire config schema`
# prints the JSON Schema for an editor (ranges of every key: docs/input-ranges.md).

# python-can keyword arguments, passed straight to can.Bus(**bus). Keys left out are taken
# from python-can's own configuration (~/can.ini, CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE).
bus:
  interface: virtual        # socketcan, virtual, udp_multicast, pcan, kvaser, slcan, ...
  channel: itire-demo       # e.g. vcan0 / can0 for socketcan
  # bitrate: 1000000        # physical buses; 1 Mbit/s carries one wheel at 1 kHz (README: bus load)
  # fd: true                # CAN FD: the node sends ITIRE_STRAIN_FD frames (four wheels per bus)
  # data_bitrate: 5000000

# dbc: ../daq/itire.dbc     # default: the packaged node contract

wheels:
  - name: w1
    node: 0                 # CAN ID = 0x100 + 0x10 * node + k
    sample_rate_hz: 1000.0  # the node's sample clock (sample time = counter / rate, anchored to bus time)
    tire: tire-table2.yaml  # relative to this file
    side: left              # left | right of the car (default from the name: FR, RR, *right* -> right)
    rosettes:               # mount angle from r1 (direction of rotation); lateral offset from the band
      # centreline, mm, + toward the outboard sidewall (mirrored on a right wheel): the default layout
      - {name: r1, mount_angle_deg: 0.0, lateral_offset_mm: 30.0}
      - {name: r2, mount_angle_deg: 0.0, lateral_offset_mm: -30.0}
      - {name: r3, mount_angle_deg: 123.75, lateral_offset_mm: 0.0}
    channels:               # channel -> DBC signal (this is the default mapping)
      r1.circ: ITIRE_STRAIN_R1.CIRC
      r1.diag: ITIRE_STRAIN_R1.DIAG
      r1.lat: ITIRE_STRAIN_R1.LAT
      r2.circ: ITIRE_STRAIN_R2.CIRC
      r2.diag: ITIRE_STRAIN_R2.DIAG
      r2.lat: ITIRE_STRAIN_R2.LAT
      r3.circ: ITIRE_STRAIN_R3.CIRC
      r3.diag: ITIRE_STRAIN_R3.DIAG
      r3.lat: ITIRE_STRAIN_R3.LAT
    bridge:                 # quarter bridge + ADC of every channel (daq/bridge.py; the simulator's defaults)
      gauge_factor: 2.1
      gauge_ohm: 120.0
      completion_ohm: 120.0
      lead_ohm: 0.5         # per wire; 2-wire connection, both in the gauge arm
      excitation_v: 2.5
      gain: 100.0
      adc_bits: 16
      adc_full_scale_v: 1.5
      shunt_cal_factor: 1.0
    # bridge_per_channel:   # overrides for single channels
    #   r3.lat: {gauge_factor: 2.08, shunt_cal_factor: 1.004}
    zero:
      mode: none            # none | config (values_ue below) | startup (median of the first `samples`)
      samples: 500
      # values_ue: {r1.circ: 12.5}

daq:
  queue_size: 200000        # frames buffered between the receive thread and the worker
  batch_size: 8192          # frames decoded per batch (at most)
  # latency-tuned for the car (bench/bench_e2e.py measures with these two; defaults 0.05 s, 32):
  batch_interval_s: 0.025   # a batch gathers this long: latency vs CPU per frame (per-batch numpy work)
  reorder_window: 8         # samples a late frame may lag before its sample is declared missing
                            # (one SocketCAN interface keeps a node's frames in order)
  socket_rcvbuf_bytes: 8388608  # kernel receive buffer asked for on socketcan/udp_multicast (0: leave it)
  bulk_receive: true        # socketcan: many frames per recvmmsg call on python-can's socket (false: bus.recv)
  silence_timeout_s: 1.0    # no frame from a node for this long: a "silent" event
  reconnect_initial_s: 0.05 # exponential backoff after a bus error / vanished interface
  reconnect_max_s: 5.0
  output_queue_size: 1024   # SampleBlocks waiting for the consumer
  # recording:              # every received frame to a rotating CAN log
  #   path: capture.blf     # relative to this file; blf | asc | log | mf4
  #   max_bytes: 100000000  # rotate at this size (0: one file)

storage: {}                 # validated by the storage layer
alerts: {}                  # validated by the alert rules (itire/health.py); every rule has defaults, e.g.
  # lateral_grip: {mu: 1.8, raise: 0.9, clear: 0.8}  # sqrt(Fx^2+Fy^2)/(mu Fz) > raise for 5 revs, 0.5 s
estimator: {}               # validated by the estimator
publish:                    # daq/publish.py: estimates back onto the bus for the dash logger
  estimates: false          # true: one ITIRE_ESTIMATE frame (ID 0x300 + 16 * node) per revolution
  use: smoothed             # smoothed | fused
  lateral: true             # and one ITIRE_LATERAL frame (0x301 + 16 * node: Fy, Mz, slip angle) after each
