# benchmarks/device_accuracy.py: rigs/sim-depth.yaml's devices and comparisons with one trial
# per gesture and level (3 s, 0.5 s rest; the laser's tap trials, no presses or holds: the
# laser is compared on taps only) so that three seeds of the three rigs simulate, compute
# contact and report in about 15 minutes on two shared cores. The seeds in the URLs are
# replaced by the benchmark's seed.
name: acc-depth
description: Indentation depth, camera and laser against the truth (short, for benchmarks/device_accuracy.py)
scene: {seed: 9}
devices:
  - name: kinect
    plugin: azure-kinect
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
    - {gesture: tap, label: "Multiple-finger tapping", params: {posture: four-fingers, taps: 4}, levels: [low, medium, high], repeats: 1, duration_s: 3, rest_s: 0.5}
    - {gesture: tap, label: "Palm tapping", params: {posture: palm, taps: 4}, levels: [low, medium, high], repeats: 1, duration_s: 3, rest_s: 0.5}
validation:
  - {name: depth, reference: laser, measured: kinect, quantity: depth}
  - {name: laser-depth, reference: truth, measured: laser, quantity: depth}
