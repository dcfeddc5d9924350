# A person, not a motor (issue 13), on the simulator driven by the real ExtMarker breathing traces
# (datasets/breathing: cycle period and amplitude varying from breath to breath, drifting
# baseline; the median cycle scaled to the profile's b):
#   build/bin/mcscan evaluate evaluation/real_breathing.yaml --out /tmp/rb --jobs 2
# - Table 1 rows "real breathing trace" and "realistic video" (the endoscope's nuisances:
#   specular highlights 0.5, motion blur over half a frame, JPEG quality 75, 10 % illumination
#   drift, 0.3 mm swelling at inhale). Truth: the trace's median cycle period and amplitude
#   (ground_truth.yaml). The phantom here (minutes); both scenes in table1.yaml and paper.yaml.
# - Closed-loop sessions on the LAC trace, with and without compensation: the trace alone, the
#   trace with the realistic video (with: the default, the measured tissue carrying the goal),
#   the paper's model carrying it (phi-only update, and the adaptive update of phi, offset,
#   amplitude, period), and the bound (the true tissue). The compensation residual (true
#   transducer vs true tissue motion while stabilised, mm RMS) is beside the NCC. Axis z: since
#   the planner checks the marker at the hover pose, axis x of this trace-driven scene fails to
#   plan (the marker would leave the view at the hover pose of every path; docs/results.md), y
#   and z complete.
name: real-breathing
description: >-
  Real breathing traces driving the simulator: Table 1 rows (trace, trace + realistic video) and
  closed-loop sessions (trace, trace + realistic video, trace + adaptive online update), with and
  without compensation.
defaults:
  timeout_s: 1200
matrix:
  - name: t1-real
    kind: fit-motion
    scenes: [phantom]
    profiles: [2]
    axes: [x, y, z]
    seed: 201
    seconds: 30
    variants:
      - {name: real-breathing-trace, options: {noise: "2", motion-trace: "breathing/201205101522-LAC-1-N-138-6.csv"}}
      - name: realistic-video
        options: {noise: "3", motion-trace: "breathing/201205181211-UAC-1-N-320-6.csv", specular: "0.5",
                  blur: "0.5", jpeg-quality: "75", illumination-drift: "0.1", deformation: "0.3"}
  - name: cl-real
    kind: session
    scenes: [phantom1]
    profiles: [2]
    axes: [z]
    seed: 1
    compensation: [true, false]
    variants:
      - {name: real-breathing-trace, options: {motion-trace: "breathing/201205101522-LAC-1-N-138-6.csv"}}
      - name: real-breathing-trace_realistic-video
        options: {noise: "3", motion-trace: "breathing/201205101522-LAC-1-N-138-6.csv", specular: "0.5", blur: "0.5",
                  blur-samples: "3", jpeg-quality: "75", illumination-drift: "0.1", deformation: "0.3"}
  # The paper's loop: the learned model carries the goal (phi-only update; the adaptive update).
  - name: cl-real-model
    kind: session
    scenes: [phantom1]
    profiles: [2]
    axes: [z]
    seed: 1
    compensation: [true]
    variants:
      - {name: real-breathing-trace_model, options: {motion-trace: "breathing/201205101522-LAC-1-N-138-6.csv",
                                                     tissue-feedback: model}}
      - name: real-breathing-trace_realistic-video_model
        options: {noise: "3", motion-trace: "breathing/201205101522-LAC-1-N-138-6.csv", specular: "0.5", blur: "0.5",
                  blur-samples: "3", jpeg-quality: "75", illumination-drift: "0.1", deformation: "0.3",
                  tissue-feedback: model}
      - {name: real-breathing-trace_adaptive-update, options: {motion-trace: "breathing/201205101522-LAC-1-N-138-6.csv",
                                                                 online-update-mode: adaptive, tissue-feedback: model}}
  # The ideal bound: the simulator's true tissue trajectory carries the goal (what a perfect
  # prediction would give with this robot and servo).
  - name: cl-real-truth
    kind: session
    scenes: [phantom1]
    profiles: [2]
    axes: [z]
    seed: 1
    compensation: [true]
    variants:
      - {name: real-breathing-trace_true-tissue-bound, options: {motion-trace: "breathing/201205101522-LAC-1-N-138-6.csv",
                                                                 tissue-feedback: truth}}
