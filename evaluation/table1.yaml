# Table 1 of the paper (issue 3) on simulation: tau and b of Eq. (1) estimated by `mcscan fit-motion`
# on simulated stereo recordings of both scenes x the three profiles x axes x, y, z x 3 trials (the
# paper's 9 trials a profile), clean (sensor noise 2 grey levels), and beside it one perturbed
# trial per axis (noise 4, 3 % cycle-to-cycle period/amplitude jitter, 0.3 mm swelling at inhale).
#   build/bin/mcscan evaluate evaluation/table1.yaml --out /tmp/t1 --jobs 2          # tables on stdout, DIR/results.md
#   build/bin/mcscan evaluate evaluation/table1.yaml --out /tmp/t1 --jobs 2 --resume # only what is missing
# Ground truth comes from each recording's ground_truth.yaml (nominal tau and b of the profile).
# Recordings: >= 2.4 breathing cycles (profile 1: tau 3 s, 8 s; profiles 2 and 3: tau 5 s, 12 s).
name: table1
description: >-
  Table 1 (motion model): 2 scenes x 3 profiles x axes x/y/z x 3 trials, clean; and one perturbed
  trial per axis (image noise, period and amplitude jitter, deformation).
defaults:
  timeout_s: 900
  options: {noise: "2"}
matrix:
  - name: t1-p1
    kind: fit-motion
    scenes: [phantom, exvivo]
    profiles: [1]
    axes: [x, y, z]
    trials: 3
    seed: 1
    seconds: 8
  - name: t1
    kind: fit-motion
    scenes: [phantom, exvivo]
    profiles: [2, 3]
    axes: [x, y, z]
    trials: 3
    seed: 1
    seconds: 12
  - name: t1-p1
    kind: fit-motion
    scenes: [phantom, exvivo]
    profiles: [1]
    axes: [x, y, z]
    seed: 101
    seconds: 8
    variants:
      - {name: perturbed, options: {noise: "4", jitter: "0.03", amplitude-jitter: "0.03", deformation: "0.3"}}
  - name: t1
    kind: fit-motion
    scenes: [phantom, exvivo]
    profiles: [2, 3]
    axes: [x, y, z]
    seed: 101
    seconds: 12
    variants:
      - {name: perturbed, options: {noise: "4", jitter: "0.03", amplitude-jitter: "0.03", deformation: "0.3"}}
  # A person, not a motor: the tissue driven by the real ExtMarker breathing traces (cycle period
  # and amplitude varying from breath to breath, drifting baseline; median cycle scaled to the
  # profile's b), and the same with the endoscope's nuisances (specular highlights, motion blur
  # over half a frame, JPEG quality 75, 10 % illumination drift, 0.3 mm swelling). Truth: the
  # trace's median cycle period and amplitude (ground_truth.yaml). docs/datasets/README.md.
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
