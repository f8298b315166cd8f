# Contact area validation on the bench (paper section 4.2, Table 3): the pressure mat.
# The mat's computer runs the vendor software and a bridge that sends touchrig's frame format
# (README: "PPS TactArray: what touchrig assumes"); give its address below.
name: lab-area
description: Contact area, depth camera against the pressure mat (paper Table 3), on hardware
session:
  output: sessions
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
  - name: mat
    plugin: tactarray
    url: tcp://192.168.1.50:7000      # the bridge on the mat's computer (or udp://0.0.0.0:7000)
    settings:
      rows: 12
      cols: 27
      rate_hz: 29.3
      calibration: calibration/SN8880-cal.txt   # the mat's Chameleon calibration file
      calibration_units: psi
      contact_threshold_kpa: 0.5
      geometry:                        # measure the receiver's forearm
        centre_y_mm: 125.0
        arm_length_mm: 250.0
        arm_radius_elbow_mm: 35.0
        arm_radius_wrist_mm: 25.0
protocol:
  order: sequential
  blocks:
    - {gesture: press, label: "Single-finger pressing", params: {fingers: single}, levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 2}
    - {gesture: press, label: "Multiple-finger pressing", params: {fingers: multi}, levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 2}
    - {gesture: hold, label: "Holding", levels: [low, medium, high], repeats: 3, duration_s: 5, rest_s: 2}
    - {gesture: shake, label: "Shaking, irregular", repeats: 1, duration_s: 30}
validation:
  - {name: area, reference: mat, measured: kinect, quantity: area}
