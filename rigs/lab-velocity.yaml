# Contact velocity validation on the bench (paper section 4.1, Table 2): the EM tracker.
# Copy this file, fill in your ports, then `touchrig check` it before the participant arrives.
#   touchrig devices            lists the serial ports and USB devices attached
#   touchrig check rigs/lab-velocity.yaml
#   touchrig record rigs/lab-velocity.yaml
name: lab-velocity
description: Contact velocity, depth camera against the EM tracker (paper Table 2), on hardware
session:
  output: sessions
  filename: "{date}_{time}_{rig}_{n:03d}.mcap"
  compression: zstd
  chunk_mb: 4
devices:
  - name: kinect
    plugin: azure-kinect             # needs the SDK: pip install 'touchrig[kinect]'
    url: usb://045e:097c             # add ?serial=000123456789 when several are attached
    settings:
      color_resolution: 720P
      color_format: MJPG             # written as delivered, not re-encoded
      depth_mode: NFOV_UNBINNED
      fps: 30
      wired_sync_mode: STANDALONE    # MASTER / SUBORDINATE with depth and subordinate delays
  - name: em
    plugin: trakstar
    # trakSTAR on USB (medSAFE 04b4:1003, driveBAY2 04b4:1008), or over RS-232:
    #   url: serial:///dev/ttyUSB0?baudrate=115200
    url: usb://04b4:1005
    settings:
      rate_hz: 240                   # 20 to 255 Hz
      format: position_quaternion    # or position_angles
      scale_in: 36                   # 36 or 72 inch full scale
      sensors: [0]                   # the sensor taped on the back of the hand near the middle MCP
      mode: stream
      transmitter_to_arm:            # where the transmitter sits in the arm frame
        translation_mm: [0.0, 0.0, -150.0]
        euler_deg: [0.0, 0.0, 0.0]   # aligned with the arm axes, as in the paper
protocol:
  order: sequential
  blocks:
    - {gesture: stroke, direction: longitudinal, levels: [low, medium, high], repeats: 3, operator_paced: true, rest_s: 2}
    - {gesture: stroke, direction: lateral, levels: [low, medium, high], repeats: 3, operator_paced: true, rest_s: 2}
    - {gesture: tap, direction: vertical, levels: [low, medium, high], repeats: 3, operator_paced: true, rest_s: 2}
    - {gesture: hold, label: "Holding, no movement", repeats: 1, duration_s: 30}
    - {gesture: shake, label: "Shaking, irregular", repeats: 1, duration_s: 30}
validation:
  - {name: velocity, reference: em, measured: kinect, quantity: velocity}
