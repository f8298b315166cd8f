# The contact-attribute accuracy benchmark (benchmarks/contact_accuracy.py; README, "Contact
# attributes: accuracy"): the camera and the truth, one trial per gesture and level, 4 s each.
#   touchrig simulate benchmarks/rigs/acc-contact.yaml --seed 11 --start 2026-01-01T00:00:00Z
name: acc-contact
description: Camera and truth only, one trial per gesture and level (strokes, taps, single-finger presses, holds, a shake)
session:
  output: sessions
scene: {seed: 11}
devices:
  - name: kinect
    plugin: azure-kinect
    url: sim://azure-kinect?seed=11
    settings: {color_resolution: 720P, depth_mode: NFOV_UNBINNED, fps: 30}
  - name: truth
    plugin: truth
protocol:
  order: sequential
  blocks:
    - {gesture: stroke, direction: longitudinal, levels: [low, medium, high], duration_s: 4}
    - {gesture: tap, direction: vertical, levels: [low, medium, high], duration_s: 4}
    - {gesture: press, label: "Single-finger pressing", params: {fingers: single}, levels: [low, medium, high], duration_s: 4}
    - {gesture: hold, levels: [low, medium, high], duration_s: 4}
    - {gesture: shake, label: "Shaking, irregular", duration_s: 4}
