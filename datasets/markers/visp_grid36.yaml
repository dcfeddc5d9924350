# ViSP's 6x6 symmetric calibration grid (visp-images-data: ViSP-images/calibration/grid36-0*.pgm).
# Spacing from ViSP's example/calibration/default-circles.cfg (Square_Size: 0.034 m); dot
# diameter from ViSP-images/calibration/grid2d.fig (radius 450 / pitch 1350 units = 2/3 pitch).
rows: 6
cols: 6
kind: symmetric
spacing_mm: 34.0
dot_diameter_mm: 22.67
