# A session on real hardware: every input is a file the set-up provides (docs/live.md, "Session
# inputs"); paths are relative to this file. Run it with
#   mcscan live --config datasets/sessions/dvrk_example.yaml --out /data/session-001
# after `mcscan calibrate hand-eye` has written hand_eye.yaml (docs/robot.md).
robot: crtk             # dVRK PSM over CRTK / ROS 1 (mcscan --version lists the back-ends built in)
camera: ros             # left/right image + camera_info topics
ultrasound: igtl        # PlusServer over OpenIGTLink
segmentation: auto      # there is no ground truth on a real set-up

calibration: calib/endoscope_stereo.yaml    # OpenCV stereo calibration (M1 D1 M2 D2 R T)
hand_eye: calib/hand_eye.yaml               # base_from_cam + ee_from_marker (mcscan calibrate hand-eye)
probe: calib/probe.yaml                     # transducer_from_us_image (spacing) + marker_from_transducer
marker: ../markers/probe_dots.yaml          # the dot plate on the probe

# The target: a region on the reference image, or a point it is grown from.
target: {point_px: [362, 301], size_mm: 18}
# Optional: the CT tumour and its registration to the camera (comparison at the end only).
ct:
  mesh: ct/tumour.stl
  cam_from_ct: ct/cam_from_ct.txt
tumour_echo: bright     # hyperechoic on the pre-operative images (automatic segmentation's polarity)

learn_s: 15
stabilise_cycles: 2
scan_speed_mm_s: 3
safety:
  max_linear_speed_mm_s: 20
  watchdog_s: 0.05        # wall clock: hold and stop when measured_cp is older
  camera_timeout_s: 0.5
  marker_lost_stop_s: 1.0
