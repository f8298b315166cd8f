# Indentation depth validation on the bench (paper section 4.3, Table 4): the laser sensor.
name: lab-depth
description: Indentation depth, depth camera against the laser sensor (paper Table 4), on hardware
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
  - name: laser
    plugin: ild1402
    # the RS422-USB converter; the sensor answers at 115200 Bd in the 1402 protocol by default
    url: serial:///dev/ttyUSB1
    settings:
      rate_hz: 1500                  # 1500, 1000, 750, 375 or 50
      measuring_range_mm: 100        # the -100 model: 50 to 150 mm from the sensor
      smr_mm: 50
      averaging: 1
      baudrate: 115200
protocol:
  order: sequential
  blocks:
    # a 'zero contact' touch at minimally perceptible force before each gesture (paper 4.3.2)
    - {gesture: tap, label: "Zero contact", params: {taps: 1}, level: low, repeats: 1, operator_paced: true}
    - {gesture: tap, label: "Multiple-finger tapping", params: {posture: four-fingers, taps: 4}, levels: [low, medium, high], repeats: 3, operator_paced: true, rest_s: 2}
    - {gesture: tap, label: "Zero contact", params: {taps: 1}, level: low, repeats: 1, operator_paced: true}
    - {gesture: tap, label: "Palm tapping", params: {posture: palm, taps: 4}, levels: [low, medium, high], repeats: 3, operator_paced: true, rest_s: 2}
validation:
  - {name: depth, reference: laser, measured: kinect, quantity: depth}
