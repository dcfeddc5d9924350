# A tiny manifest that runs in seconds (the unit tests run one like it; `scripts/test` does not
# need it): fit-motion on the two real breathing traces, and NCC of a short simulated sequence
# with and without compensation.
#   build/bin/mcscan evaluate evaluation/smoke.yaml --out /tmp/smoke --jobs 2
name: smoke
description: Smoke test of mcscan evaluate (real breathing traces, one short simulated NCC pair)
defaults:
  timeout_s: 300
experiments:
  - id: breathing-lac
    kind: fit-motion
    trace: ../datasets/breathing/201205101522-LAC-1-N-138-6.csv
    groups: {scene: volunteer}
  - id: breathing-uac
    kind: fit-motion
    trace: ../datasets/breathing/201205181211-UAC-1-N-320-6.csv
    groups: {scene: volunteer}
matrix:
  - name: ncc
    kind: ncc
    scenes: [phantom]
    profiles: [1]
    axes: [z]
    seconds: 4
    compensation: [true, false]
