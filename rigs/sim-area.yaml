# Contact area validation (paper section 4.2, Table 3), on the virtual scene.
name: sim-area
description: Contact area, depth camera against the pressure mat (paper Table 3), simulated
session:
  output: sessions
scene: {seed: 8}
devices:
  - name: kinect
    plugin: azure-kinect
    # the emulator ray casts the scene with the fixture camera's real calibration
    url: sim://azure-kinect?seed=8
    settings: {color_resolution: 720P, depth_mode: NFOV_UNBINNED, fps: 30}
  - name: truth
    plugin: truth
  - name: mat
    plugin: tactarray
    url: sim://tactarray?seed=8&link=tcp
    settings: {rate_hz: 29.3, contact_threshold_kpa: 0.5}
protocol:
  order: sequential
  blocks:
    - {gesture: press, label: "Single-finger pressing", params: {fingers: single}, levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 1}
    - {gesture: press, label: "Multiple-finger pressing", params: {fingers: multi}, levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 1}
    - {gesture: hold, label: "Holding", levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 1}
    - {gesture: shake, label: "Shaking, irregular", repeats: 1, duration_s: 30}
validation:
  - {name: area, reference: mat, measured: kinect, quantity: area}
  - {name: mat-area, reference: truth, measured: mat, quantity: area}
