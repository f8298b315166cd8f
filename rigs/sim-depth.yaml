# Indentation depth validation (paper section 4.3, Table 4), on the virtual scene.
name: sim-depth
description: Indentation depth, depth camera against the laser sensor and the pressure mat (paper Table 4), simulated
session:
  output: sessions
scene: {seed: 9}
devices:
  - name: kinect
    plugin: azure-kinect
    # the emulator ray casts the scene with the fixture camera's real calibration
    url: sim://azure-kinect?seed=9
    settings: {color_resolution: 720P, depth_mode: NFOV_UNBINNED, fps: 30}
  - name: truth
    plugin: truth
  - name: laser
    plugin: ild1402
    # the beam over the middle of the forearm; the sensor 140 mm above the arm top
    url: sim://ild1402?seed=9
    settings: {rate_hz: 1500}
protocol:
  order: sequential
  blocks:
    # with the laser sensor: four quick taps per trial
    - {gesture: tap, label: "Multiple-finger tapping", params: {posture: four-fingers, taps: 4}, levels: [low, medium, high], repeats: 3, duration_s: 4, rest_s: 1}
    - {gesture: tap, label: "Palm tapping", params: {posture: palm, taps: 4}, levels: [low, medium, high], repeats: 3, duration_s: 4, rest_s: 1}
    # with the pressure mat
    - {gesture: press, label: "Single-finger pressing", params: {fingers: single}, levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 1}
    - {gesture: press, label: "Multiple-finger pressing", params: {fingers: multi}, levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 1}
    - {gesture: hold, label: "Holding", levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 1}
validation:
  - {name: depth, reference: laser, measured: kinect, quantity: depth}
  - {name: laser-depth, reference: truth, measured: laser, quantity: depth}
