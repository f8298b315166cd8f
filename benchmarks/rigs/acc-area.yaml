# benchmarks/device_accuracy.py: rigs/sim-area.yaml's devices and comparisons with one trial
# per gesture and level (3 s, 0.5 s rest; no multiple-finger presses) so that three seeds of
# the three rigs simulate, compute contact and report in about 15 minutes on two shared cores.
# The seeds in the URLs are replaced by the benchmark's seed.
name: acc-area
description: Contact area, camera and pressure mat against the truth (short, for benchmarks/device_accuracy.py)
scene: {seed: 8}
devices:
  - name: kinect
    plugin: azure-kinect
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
    - {gesture: press, label: "Single-finger pressing", params: {fingers: single}, levels: [low, medium, high], repeats: 1, duration_s: 3, rest_s: 0.5}
    - {gesture: hold, label: "Holding", levels: [low, medium, high], repeats: 1, duration_s: 3, rest_s: 0.5}
    - {gesture: shake, label: "Shaking, irregular", repeats: 1, duration_s: 4}
validation:
  - {name: area, reference: mat, measured: kinect, quantity: area}
  - {name: mat-area, reference: truth, measured: mat, quantity: area}
