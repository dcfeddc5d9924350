# Closed-loop `mcscan live` sessions on the ex vivo scene (a liver lobe: dark, glossy, a specular
# highlight that moves with the light; tissue that yields under the pressed probe), profiles 1-3,
# motion along z, with and without compensation (issue 13 item 6). Expert segmentation (the
# tumour's true cross-sections), as in the default session.
#   build/bin/mcscan evaluate evaluation/exvivo.yaml --out /tmp/exvivo --jobs 2
name: exvivo
description: >-
  Ex vivo closed-loop sessions: profiles 1-3, axis z, with and without motion compensation.
defaults:
  timeout_s: 900
matrix:
  - name: xv
    kind: session
    scenes: [exvivo]
    profiles: [1, 2, 3]
    axes: [z]
    seed: 1
    compensation: [true, false]
    # The paper's loop: the learned Eq. (1) model carries the goal (not mcscan's default, measured).
    args: {live: [--tissue-feedback, model]}
