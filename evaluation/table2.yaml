# Table 2 of the paper (issue 5) on simulation: tumour location and diameter error against the
# CT ground truth, for the two kidney phantoms x the three motion profiles, from closed-loop
# `mcscan live` sessions with motion compensation (learn, plan, scan, segment AUTOMATICALLY, mesh,
# compare), one session per motion axis x, y, z (3 trials a cell). Each session meshes both the
# paper's loft and the CGAL alpha wrap; the table shows them side by side.
#   build/bin/mcscan evaluate evaluation/table2.yaml --out /tmp/t2 --jobs 2
name: table2
description: >-
  Table 2 (tumour location and diameter error): phantom 1 and phantom 2 x profiles 1-3 x axes
  x/y/z, closed-loop sessions with compensation and automatic segmentation; loft and alpha wrap.
defaults:
  timeout_s: 900
matrix:
  - name: t2
    kind: session
    scenes: [phantom1, phantom2]
    profiles: [1, 2, 3]
    axes: [x, y, z]
    seed: 1
    compensation: true
    # The paper's loop: the learned Eq. (1) model carries the goal (not mcscan's default, measured).
    args: {live: [--segmentation, auto, --tissue-feedback, model]}
