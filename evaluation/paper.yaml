# Reproduces the paper's Table 1, Table 2 and NCC figure (Zhang et al., MICCAI 2017) on the
# simulator, with one command (docs/evaluation.md; results in docs/results.md):
#   build/bin/mcscan evaluate evaluation/paper.yaml --out /tmp/e --jobs 2
#   build/bin/mcscan evaluate evaluation/paper.yaml --out /tmp/e --jobs 2 --resume   # seconds
# The parts alone: evaluation/table1.yaml (with a perturbed run), evaluation/table2.yaml.
name: paper
description: >-
  Table 1 (motion model: phantom and ex-vivo scenes x 3 profiles x axes x/y/z x 3 trials), the NCC
  figure (ultrasound stabilisation with ideal compensation vs a static probe, both scenes x 3
  profiles x axes x/y/z) and Table 2 with the closed-loop table (mcscan live sessions on the two
  kidney phantoms x 3 profiles x axes x/y/z, with and without compensation, automatic
  segmentation, loft and alpha wrap), all on simulation with exact ground truth.
defaults:
  seconds: 12        # 300 frames at 25 Hz: 2.4 breathing cycles of profiles 2 and 3
  timeout_s: 900
matrix:
  # Table 1: tau and b estimated by `mcscan fit-motion` on simulated stereo recordings (sensor
  # noise 2 grey levels); ground truth from each recording's ground_truth.yaml. 9 trials a
  # profile, 3 per axis, as the paper. Profile 1 (tau 3 s) needs only 8 s for 2.7 cycles.
  - name: t1
    kind: fit-motion
    scenes: [phantom, exvivo]
    profiles: [1]
    axes: [x, y, z]
    trials: 3
    seed: 1
    seconds: 8
    options: {noise: "2"}
  - name: t1
    kind: fit-motion
    scenes: [phantom, exvivo]
    profiles: [2, 3]
    axes: [x, y, z]
    trials: 3
    seed: 1
    options: {noise: "2"}
  # Table 1 on real breathing (ExtMarker traces) and with a realistic video (highlights, motion
  # blur, JPEG, illumination drift, swelling): evaluation/table1.yaml, docs/datasets/README.md.
  - name: t1-real
    kind: fit-motion
    scenes: [phantom, exvivo]
    profiles: [2]
    axes: [x, y, z]
    seed: 201
    seconds: 30
    variants:
      - {name: real-breathing-trace, options: {noise: "2", motion-trace: "breathing/201205101522-LAC-1-N-138-6.csv"}}
      - name: realistic-video
        options: {noise: "3", motion-trace: "breathing/201205181211-UAC-1-N-320-6.csv", specular: "0.5",
                  blur: "0.5", jpeg-quality: "75", illumination-drift: "0.1", deformation: "0.3"}
  # NCC figure: every frame's NCC to the exhale frame, with (probe moving with the tissue) and
  # without (probe resting still) compensation; one trial per axis.
  - name: ncc
    kind: ncc
    scenes: [phantom, exvivo]
    profiles: [1, 2, 3]
    axes: [x, y, z]
    seed: 1
    compensation: [true, false]
  # Table 2 and the closed-loop table: whole simulated sessions (learn, plan, scan with or
  # without compensation, segment automatically, mesh, compare with the scene's CT mesh); one
  # trial per axis.
  - name: t2
    kind: session
    scenes: [phantom1, phantom2]
    profiles: [1, 2, 3]
    axes: [x, y, z]
    seed: 1
    compensation: [true, false]
    # The paper's loop: the learned Eq. (1) model carries the goal (mcscan's default, measured
    # tissue feedback, is evaluated in evaluation/real_breathing.yaml).
    args: {live: [--segmentation, auto, --tissue-feedback, model]}
