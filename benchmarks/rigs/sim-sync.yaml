# The offline sync accuracy check: every serial and network instrument through its emulator,
# each clock 50 ppm off the host's, serial delivery in USB-serial bursts of 1 to 16 ms.
#   touchrig record benchmarks/rigs/sim-sync.yaml --auto --duration 120
#   touchrig sync SESSION.mcap
name: sim-sync
description: Sync accuracy, all simulated instruments, 50 ppm drift, 1-16 ms bursts
session:
  output: sessions
scene: {seed: 5}
devices:
  - name: truth
    plugin: truth
  - name: em
    plugin: trakstar
    url: sim://trakstar?seed=5&drift_ppm=50&burst_min_ms=1&burst_max_ms=16
    settings: {rate_hz: 240}
  - name: laser
    plugin: ild1402
    url: sim://ild1402?seed=5&drift_ppm=-50&burst_ms=16
    settings: {rate_hz: 1500}
  - name: sig
    plugin: sim-signal
    url: sim://sim-signal?seed=5&drift_ppm=50&burst_ms=8&drop_prob=0.001
    settings: {rate_hz: 1500, channels: 3, frame_rate_hz: 30, frame_width: 160, frame_height: 120}
  - name: mat
    plugin: tactarray
    url: sim://tactarray?seed=5&link=tcp&drift_ppm=50
    settings: {rate_hz: 29.3}
protocol:
  order: sequential
  blocks:
    - {gesture: tap, direction: vertical, levels: [low, medium, high], repeats: 4, duration_s: 5}
    - {gesture: stroke, direction: longitudinal, levels: [low, medium, high], repeats: 4, duration_s: 6}
    - {gesture: press, levels: [low, medium, high], repeats: 4, duration_s: 5}
