# TEST ONLY: the drive the simulator unit sends (over and over) in the UML systemd chain.
# Two rosettes at 500 Hz: 1000 strain + 50 angle + 5 status = 1055 frames/s, paced.
name: uml-systemd-chain
sample_rate_hz: 500.0
layout:
  - {name: r1, mount_angle_deg: 0.0}
  - {name: r3, mount_angle_deg: 123.75}
measurement: {ideal: false, noise_ue_rms: 2.0, offset_ue: 20.0}
segments:
  - {revolutions: 10, fz_n: 500.0, speed_kmh: 10.0, slip_ratio: 0.0}
  - {revolutions: 10, fz_n: 700.0, speed_kmh: 10.0, slip_ratio: 0.03}
