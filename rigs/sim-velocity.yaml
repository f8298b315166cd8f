# Contact velocity validation (paper section 4.1, Table 2), on the virtual scene.
# The depth camera, the EM tracker and the scene's truth (hand joints, MCP velocity, contact)
# record the same protocol.
name: sim-velocity
description: Contact velocity, depth camera against the EM tracker (paper Table 2), simulated
session:
  output: sessions
scene: {seed: 7}
devices:
  - name: kinect
    plugin: azure-kinect
    # the emulator ray casts the scene with the fixture camera's real calibration
    url: sim://azure-kinect?seed=7
    settings: {color_resolution: 720P, depth_mode: NFOV_UNBINNED, fps: 30}
  - name: truth
    plugin: truth
    settings: {hand_rate_hz: 100, contact_rate_hz: 30}
  - name: em
    plugin: trakstar
    # the transmitter sits at the arm frame's origin, aligned with the arm axes (as in the
    # paper); the emulator's tx_* options and the driver's transmitter_to_arm must agree
    url: sim://trakstar?seed=7
    settings: {rate_hz: 240, format: position_quaternion, scale_in: 36, sensors: [0]}
protocol:
  order: sequential
  blocks:
    - {gesture: stroke, direction: longitudinal, levels: [low, medium, high], repeats: 3, duration_s: 6, rest_s: 1}
    - {gesture: stroke, direction: lateral, levels: [low, medium, high], repeats: 3, duration_s: 6, rest_s: 1}
    - {gesture: tap, direction: vertical, levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 1}
    - {gesture: hold, label: "Holding, no movement", level: medium, repeats: 1, duration_s: 30}
    - {gesture: shake, label: "Shaking, irregular", repeats: 1, duration_s: 30}
validation:
  - {name: velocity, reference: em, measured: kinect, quantity: velocity}
  - {name: em-velocity, reference: truth, measured: em, quantity: velocity}
