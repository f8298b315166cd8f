name: bench-serial
description: The laser at 1.5 kHz and the EM tracker at 240 Hz through their emulators
scene: {seed: 4}
devices:
  - name: laser
    plugin: ild1402
    url: sim://ild1402?seed=4
    settings: {rate_hz: 1500}
  - name: em
    plugin: trakstar
    url: sim://trakstar?seed=4
    settings: {rate_hz: 240}
protocol:
  order: sequential
  blocks:
    - {gesture: tap, direction: vertical, levels: [low, medium, high], repeats: 10, duration_s: 5}
    - {gesture: stroke, direction: longitudinal, levels: [low, medium, high], repeats: 10, duration_s: 10}
    - {gesture: shake, repeats: 10, duration_s: 15}
