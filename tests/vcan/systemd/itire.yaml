# TEST ONLY: /etc/itire/itire.yaml of the UML systemd chain (tests/vcan/run.sh --systemd).
# UML is one slow CPU: one wheel, two rosettes (r1, r3) at 500 Hz, matching chain-scenario.yaml
# (the same as tests/vcan/test_chain_logger.py).
bus: {interface: socketcan, channel: can0}
wheels:
  - name: w1
    node: 0
    sample_rate_hz: 500.0
    rosettes:
      - {name: r1, mount_angle_deg: 0.0}
      - {name: r3, mount_angle_deg: 123.75}
# the simulator unit restarts between drives (RestartSec=1 + a slow import under UML)
daq: {silence_timeout_s: 10.0}
storage: {flush_interval_s: 0.1}
