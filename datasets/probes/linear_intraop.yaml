# Intraoperative linear probe, modelled on the paper's Aloka UST-533 (a T-shaped intraoperative
# linear transducer). The values are typical for this class of probe, not a datasheet: see
# docs/ultrasound.md. Frames: docs/frames.md (D: x along the array, z into the tissue).
type: linear
name: linear_intraop
footprint_width_mm: 38.0       # aperture = image width
depth_mm: 40.0                 # imaging depth = image height
width_px: 640
height_px: 480
pixel_spacing_mm: [0.059375, 0.0833333]   # footprint/width, depth/height (checked)
center_frequency_mhz: 7.5
axial_resolution_mm: 0.3       # PSF FWHM along the beam
lateral_resolution_mm: 0.6     # PSF FWHM along the array
elevation_thickness_mm: 1.5    # slice thickness
attenuation_db_per_cm_mhz: 0.5
dynamic_range_db: 50
# marker_from_transducer (row-major 4x4, mm): the dot plate on the back of the drop-in probe,
# 12 mm above the face, facing away from the tissue (rotation pi about x), the 5x3 dot grid of
# datasets/markers/probe_dots.yaml centred on the probe axis.
marker_from_transducer: [1, 0, 0, 6.25,  0, -1, 0, -5,  0, 0, -1, -12,  0, 0, 0, 1]
