# The demo: a short simulated validation session, one trial of each kind of gesture.
#   touchrig demo            (records this rig unattended and describes the session)
name: sim-demo
description: Short simulated validation session (one trial per gesture of Tables 2 to 4)
session:
  output: sessions
scene: {seed: 1}
devices:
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
  - name: sig
    plugin: sim-signal
    url: sim://sim-signal?seed=1&drift_ppm=40&drop_prob=0.001
    settings: {rate_hz: 1500, channels: 3}
protocol:
  order: sequential
  blocks:
    - {gesture: stroke, direction: longitudinal, level: medium, duration_s: 4}
    - {gesture: tap, direction: vertical, level: medium, duration_s: 3}
    - {gesture: press, label: "Single-finger pressing", params: {fingers: single}, level: high, duration_s: 4}
    - {gesture: hold, level: medium, duration_s: 4}
    - {gesture: shake, label: "Shaking, irregular", duration_s: 4}
# what `touchrig report` (and the end of `touchrig demo`) compares; tolerance: the largest
# acceptable mean absolute error, in the quantity's unit (mm/s, mm)
validation:
  - {name: em-velocity, reference: truth, measured: em, quantity: velocity, tolerance: 20}
  - {name: laser-depth, reference: truth, measured: laser, quantity: depth, tolerance: 1.0}
