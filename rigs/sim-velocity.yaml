# Contact velocity validation (paper section 4.1, Table 2), on the virtual scene.
# The EM tracker and the depth camera join this rig when their emulators land; until then it
# records the scene's truth (hand joints, MCP velocity, contact) for the same protocol.
name: sim-velocity
description: Contact velocity, depth camera against the EM tracker (paper Table 2), simulated
session:
  output: sessions
scene: {seed: 7}
devices:
  - name: truth
    plugin: truth
    settings: {hand_rate_hz: 100, contact_rate_hz: 30}
protocol:
  order: sequential
  blocks:
    - {gesture: stroke, direction: longitudinal, levels: [low, medium, high], repeats: 3, duration_s: 6, rest_s: 1}
    - {gesture: stroke, direction: lateral, levels: [low, medium, high], repeats: 3, duration_s: 6, rest_s: 1}
    - {gesture: tap, direction: vertical, levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 1}
    - {gesture: hold, label: "Holding, no movement", level: medium, repeats: 1, duration_s: 30}
    - {gesture: shake, label: "Shaking, irregular", repeats: 1, duration_s: 30}
validation:
  - {name: velocity, reference: truth, measured: truth, quantity: velocity}
