# bench_report.py --rig benchmarks/rigs/sim-report-camera.yaml: sim-report.yaml with the
# camera, so that the report's time includes the contact attributes (simulating the camera
# takes about 1.4 s of wall time per virtual second: use --duration for a shorter session).
name: sim-report-camera
description: Tables 2-4 with the camera, the EM tracker, the pressure mat, the laser and the truth
scene: {seed: 11}
devices:
  - name: kinect
    plugin: azure-kinect
    url: sim://azure-kinect?seed=11
    settings: {color_resolution: 720P, depth_mode: NFOV_UNBINNED, fps: 30}
  - {name: truth, plugin: truth, settings: {hand_rate_hz: 100, contact_rate_hz: 30}}
  - {name: em, plugin: trakstar, url: "sim://trakstar?seed=11", settings: {rate_hz: 240}}
  - {name: laser, plugin: ild1402, url: "sim://ild1402?seed=11", settings: {rate_hz: 1500}}
  - name: mat
    plugin: tactarray
    url: "sim://tactarray?seed=11"
    settings: {rate_hz: 29.3, contact_threshold_kpa: 0.5}
protocol:
  blocks:
    - {gesture: stroke, direction: longitudinal, levels: [low, medium, high], repeats: 3, duration_s: 6, rest_s: 1}
    - {gesture: stroke, direction: lateral, levels: [low, medium, high], repeats: 3, duration_s: 6, rest_s: 1}
    - {gesture: tap, direction: vertical, levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 1}
    - {gesture: hold, label: "Holding, no movement", level: medium, repeats: 1, duration_s: 90}
    - {gesture: shake, label: "Shaking, irregular", repeats: 1, duration_s: 90}
    - {gesture: press, label: "Single-finger pressing", params: {fingers: single}, levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 1}
    - {gesture: press, label: "Multiple-finger pressing", params: {fingers: multi}, levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 1}
    - {gesture: hold, label: "Holding", levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 1}
    - {gesture: tap, label: "Multiple-finger tapping", params: {posture: four-fingers, taps: 4}, levels: [low, medium, high], repeats: 3, duration_s: 4, rest_s: 1}
    - {gesture: tap, label: "Palm tapping", params: {posture: palm, taps: 4}, levels: [low, medium, high], repeats: 3, duration_s: 4, rest_s: 1}
validation:
  - {name: em-velocity, reference: truth, measured: em, quantity: velocity, tolerance: 20}
  - {name: mat-area, reference: truth, measured: mat, quantity: area}
  - {name: laser-depth, reference: truth, measured: laser, quantity: depth, tolerance: 1.0}
  - {name: force-depth, reference: mat, measured: truth, quantity: depth}
