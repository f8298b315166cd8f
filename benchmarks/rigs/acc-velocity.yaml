# benchmarks/device_accuracy.py: rigs/sim-velocity.yaml's devices and comparisons with one
# trial per gesture and level (3 s, 0.5 s rest) so that three seeds of the three rigs simulate,
# compute contact and report in about 15 minutes on two shared cores. The seeds in the URLs
# are replaced by the benchmark's seed.
name: acc-velocity
description: Contact velocity, camera and EM tracker against the truth (short, for benchmarks/device_accuracy.py)
scene: {seed: 7}
devices:
  - name: kinect
    plugin: azure-kinect
    url: sim://azure-kinect?seed=7
    settings: {color_resolution: 720P, depth_mode: NFOV_UNBINNED, fps: 30}
  - name: truth
    plugin: truth
    settings: {hand_rate_hz: 100, contact_rate_hz: 30}
  - name: em
    plugin: trakstar
    url: sim://trakstar?seed=7
    settings: {rate_hz: 240, format: position_quaternion, scale_in: 36, sensors: [0]}
protocol:
  order: sequential
  blocks:
    - {gesture: stroke, direction: longitudinal, levels: [low, medium, high], repeats: 1, duration_s: 3, rest_s: 0.5}
    - {gesture: tap, direction: vertical, levels: [low, medium, high], repeats: 1, duration_s: 3, rest_s: 0.5}
    - {gesture: hold, label: "Holding, no movement", level: medium, repeats: 1, duration_s: 3, rest_s: 0.5}
    - {gesture: shake, label: "Shaking, irregular", repeats: 1, duration_s: 4}
validation:
  - {name: velocity, reference: em, measured: kinect, quantity: velocity}
  - {name: em-velocity, reference: truth, measured: em, quantity: velocity}
