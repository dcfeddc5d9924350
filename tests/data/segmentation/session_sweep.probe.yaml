# The session probe (datasets/probes/linear_intraop.yaml) for the cropped frames of session_sweep.igs.mha:
# pixel (u, v) of the crop is (u + 330, v + 64) of the 640 x 480 frame.
transducer_from_us_image: [0.059375, 0.0, 0.0, 0.6234375000000014, 0.0, 0.0, -1.0, 0.0, 0.0, 0.08333333333333333, 0.0, 5.375, 0.0, 0.0, 0.0, 1.0]
marker_from_transducer: [1, 0, 0, 6.25, 0, -1, 0, -5, 0, 0, -1, -12, 0, 0, 0, 1]
