# Training scene for the eraser label set: reversed sleeve orientation, scan lower.
name: eraser_b
description: training - eraser sleeve on the other end, lower scan
frame_id: base
sound_speed: 343.0
seed: 1072
classes: ['paper|vinyl', 'vinyl', 'paper|air']
objects:
  - name: eraser_bare
    shape: box
    center: [0.0, -0.015, 0.005]
    size: [0.020, 0.030, 0.010]
    material: vinyl
  - name: sleeve_on_eraser
    shape: box
    center: [0.0, 0.010, 0.0052]
    size: [0.0204, 0.020, 0.0104]
    wall: {material: paper, thickness: 0.0002}
    fill: {material: vinyl, level: 0.0104}
  - name: sleeve_empty
    shape: box
    center: [0.0, 0.035, 0.0052]
    size: [0.0204, 0.030, 0.0104]
    wall: {material: paper, thickness: 0.0002}
scans:
  - type: line
    start: [-0.002, -0.028, 0.019]
    end: [-0.002, 0.048, 0.019]
    beam: [0.0, 0.0, -1.0]
    points: 120
