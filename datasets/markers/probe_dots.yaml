# The probe's circular-dot marker (simulated stand-in for the KeySurgical dot pattern of the paper):
# an asymmetric grid (unambiguous orientation), 5 rows of 3 dots; dots in a row 2*spacing apart,
# odd rows shifted by spacing (OpenCV convention). Footprint about 12.5 x 10 mm plus plate border.
rows: 5
cols: 3
kind: asymmetric
spacing_mm: 2.5
dot_diameter_mm: 1.8
