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
validation:
  - {name: velocity, reference: truth, measured: truth, quantity: velocity}
