# The demo: the paper's system on the virtual scene, one short trial of each kind of gesture.
#   touchrig demo            (records this rig with `touchrig simulate` and describes it)
#   touchrig simulate rigs/sim-demo.yaml
name: sim-demo
description: Short simulated validation session, the paper's camera, EM tracker, laser and pressure mat (one trial per gesture of Tables 2 to 4)
session:
  output: sessions
scene: {seed: 1}
devices:
  - name: kinect
    plugin: azure-kinect
    # the emulator ray casts the scene with the fixture camera's real calibration
    url: sim://azure-kinect?seed=1
    settings: {color_resolution: 720P, depth_mode: NFOV_UNBINNED, fps: 30}
  - name: truth
    plugin: truth
  - name: em
    plugin: trakstar
    url: sim://trakstar?seed=1
    settings: {rate_hz: 240}
  - name: laser
    plugin: ild1402
    # the beam over the middle of the forearm; the sensor 140 mm above the arm top
    url: sim://ild1402?seed=1
    settings: {rate_hz: 1500}
  - name: mat
    plugin: tactarray
    url: sim://tactarray?seed=1
    settings: {rate_hz: 29.3, contact_threshold_kpa: 0.5}
protocol:
  order: sequential
  blocks:
    - {gesture: stroke, direction: longitudinal, level: medium, duration_s: 4}
    - {gesture: tap, direction: vertical, level: medium, duration_s: 3}
    - {gesture: press, label: "Single-finger pressing", params: {fingers: single}, level: high, duration_s: 4}
    - {gesture: hold, level: medium, duration_s: 4}
    - {gesture: shake, label: "Shaking, irregular", duration_s: 4}
# what `touchrig report` (and the end of `touchrig demo`) compares, as the paper's section 4
# did; tolerance: the largest acceptable mean absolute error, in the quantity's unit (mm/s,
# mm^2, mm): the paper's figures (velocity 1-2 cm/s, area 2-6 cm^2 for presses and 11 cm^2 for
# holding; depth damped) and the instruments' data sheets. Every device is also compared
# with the truth (the camera by the tolerances of its comparisons above).
validation:
  - {name: velocity, reference: em, measured: kinect, quantity: velocity, tolerance: 20}
  - {name: area, reference: mat, measured: kinect, quantity: area, tolerance: 600}
  - {name: depth, reference: laser, measured: kinect, quantity: depth, tolerance: 2.0}
  - {name: force-depth, reference: mat, measured: kinect, quantity: depth}
  - {name: em-velocity, reference: truth, measured: em, quantity: velocity, tolerance: 20}
  - {name: mat-area, reference: truth, measured: mat, quantity: area, tolerance: 300}
  - {name: laser-depth, reference: truth, measured: laser, quantity: depth, tolerance: 1.0}
