# Reproduces the paper's Table 1, Table 2 and NCC figure (Zhang et al., MICCAI 2017) on the
# simulator, with one command (docs/evaluation.md; results in docs/results.md):
#   build/bin/mcscan evaluate evaluation/paper.yaml --out /tmp/e --jobs 2
#   build/bin/mcscan evaluate evaluation/paper.yaml --out /tmp/e --jobs 2 --resume   # seconds
name: paper
description: >-
  Table 1 (motion model: 2 scenes x 3 profiles x axes x/y/z x 3 trials), the NCC figure (ultrasound
  stabilisation with ideal compensation vs a static probe, same grid) and Table 2 (tumour location
  and diameter error of closed-loop mcscan live sessions on the two kidney phantoms, with and
  without compensation), all on simulation with exact ground truth.
defaults:
  seconds: 12        # 300 frames at 25 Hz: 4 breathing cycles of profile 1, 2.4 of profiles 2 and 3
  timeout_s: 1500
matrix:
  # Table 1: tau and b estimated by `mcscan fit-motion` on simulated stereo recordings; ground
  # truth from each recording's ground_truth.yaml. 9 trials a profile, 3 per axis, as the paper.
  - name: t1
    kind: fit-motion
    scenes: [phantom, exvivo]
    profiles: [1, 2, 3]
    axes: [x, y, z]
    trials: 3
    seed: 1
  # NCC figure: every frame's NCC to the exhale frame, with (probe moving with the tissue) and
  # without (probe resting still) compensation.
  - name: ncc
    kind: ncc
    scenes: [phantom, exvivo]
    profiles: [1, 2, 3]
    axes: [x, y, z]
    trials: 1
    seed: 1
    compensation: [true, false]
  # Table 2 and the closed-loop table: whole simulated sessions (learn, plan, scan with or
  # without compensation, segment, mesh, compare with the scene's CT mesh).
  - name: t2
    kind: session
    scenes: [phantom1, phantom2]
    profiles: [1, 2, 3]
    axes: [z]
    trials: 1
    seed: 1
    compensation: [true, false]
pending:
  - "tumour experiments on simulated sweeps (segment -> mesh -> compare on a `simulate ultrasound` sequence): the simulator has no probe sweep over a tumour yet; Table 2 comes from the closed-loop sessions, and `kind: tumour` runs on recorded sweeps (sequence + CT mesh + cam_from_ct)."
