# Training scene for the eraser label set: sleeve pushed to another position, scan higher.
name: eraser_a
description: training - eraser with the sleeve at another position
frame_id: base
sound_speed: 343.0
seed: 1071
classes: ['paper|vinyl', 'vinyl', 'paper|air']
objects:
  - name: sleeve_empty
    shape: box
    center: [0.0, -0.015, 0.0052]
    size: [0.0204, 0.030, 0.0104]
    wall: {material: paper, thickness: 0.0002}
  - name: sleeve_on_eraser
    shape: box
    center: [0.0, 0.010, 0.0052]
    size: [0.0204, 0.020, 0.0104]
    wall: {material: paper, thickness: 0.0002}
    fill: {material: vinyl, level: 0.0104}
  - name: eraser_bare
    shape: box
    center: [0.0, 0.035, 0.005]
    size: [0.020, 0.030, 0.010]
    material: vinyl
scans:
  - type: line
    start: [0.002, -0.028, 0.0215]
    end: [0.002, 0.048, 0.0215]
    beam: [0.0, 0.0, -1.0]
    points: 120
