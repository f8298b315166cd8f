# A framework smoke rig: one synthetic source, no instrument needed.
#   touchrig check rigs/sim-signal.yaml
#   touchrig record rigs/sim-signal.yaml --auto --duration 5
name: sim-signal
description: Synthetic multi-rate source (1.5 kHz signal + 30 Hz 16-bit frames) on a drifting clock
session:
  output: sessions
  filename: "{date}_{time}_{rig}_{n:03d}.mcap"
  compression: zstd
  chunk_mb: 4
  flush_interval_s: 1.0
devices:
  - name: sig
    plugin: sim-signal
    # The emulator's physics are URL options: clock drift, start offset, loss, bursts.
    url: sim://sim-signal?seed=1&drift_ppm=40&drop_prob=0.001&burst_max_ms=4
    settings: {rate_hz: 1500, channels: 3, frame_rate_hz: 30, frame_width: 320, frame_height: 240}
protocol:
  order: shuffled
  seed: 1
  blocks:
    - {gesture: stroke, direction: longitudinal, levels: [low, medium, high], repeats: 1, duration_s: 1}
    - {gesture: hold, repeats: 1, operator_paced: true}
